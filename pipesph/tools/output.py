"""Writers: the scalar time series (``series.nc``), particle snapshots (``particles.nc``) and
the same snapshots for ParaView (``particles.vtkhdf``).

All are observers: they also record the initial state, write every ``every`` steps and at
each of their ``times`` (the time loop lands on each exactly, so ``ds.sel(time=t)`` finds
it), always record the last completed step, and flush after every record (see
:mod:`pipesph.io.netcdf` and :mod:`pipesph.io.vtkhdf`), so a run killed at any moment leaves
valid files with every completed record.

The NetCDF files follow the CF conventions (``Conventions = "CF-1.10"``): one time
coordinate ``time`` (``standard_name = "time"``), ``units`` and ``long_name`` on every
variable, integers stored as integers (no ``_FillValue``: xarray returns them as int), the
global attributes ``title``, ``history``, ``source``, ``references`` and every pipeline
parameter as its own attribute ``param_<name>``.
"""
from __future__ import annotations

import json
import numbers
import time as _time
import tomllib

import numpy as np

from ..engine.standard import KINDS
from ..engine.tool import Tool
from ..engine.tool_parameters import Param, at_least
from ..engine.variables import Field, Scalar
from ..io.netcdf import ParticleWriter, SeriesWriter

#: scalars that are bookkeeping, not results
INTERNAL_SCALARS = {"rate_evaluations", "analysis_evaluations", "inner_iteration", "E_total0",
                    "E_k0", "inner_residual0", "E_k_initial"}
COMPONENTS = {"r": ("x", "y", "z"), "u": ("u", "v", "w")}
#: CF ``axis`` of the position components in particles.nc (auxiliary coordinates of the
#: particles: x, y in 2-D, x, y, z in 3-D)
POSITION_AXES = {"x": "X", "y": "Y", "z": "Z"}
DEFAULT_FIELDS = ("r", "u", "rho", "p", "m", "e_gradgamma")
CONVENTIONS = "CF-1.10"
REFERENCES = ("J. L. Cercos-Pita, P. Merino-Alonso et al. (2023), The role of time "
              "integration in energy conservation in SPH fluid dynamics simulations")
#: code of "none" in an integer variable (a boolean or a counter before the first step)
NONE = -1


def _pipeline_scalars(root) -> dict[str, Scalar]:
    """Scalars that change during the run: written inside a time loop, plus dt and step."""
    from ..engine.build import walk
    from ..engine.standard import std
    from .control import TimeLoop

    found: dict[str, Scalar] = {"dt": std("dt"), "step": std("step")}
    for loop in walk(root):
        if not isinstance(loop, TimeLoop):
            continue
        for tool in walk(loop):
            for var in tool.outputs():
                if isinstance(var, Scalar) and var.name not in found:
                    found[var.name] = var
    return found


def plain_file_name(name: str) -> str | None:
    """None for a plain file name; else what was expected (outputs stay in the run folder)."""
    bad = not name or "/" in name or "\\" in name or name in (".", "..")
    return "a plain file name inside the output directory (no folders)" if bad else None


def _resuming(context) -> bool:
    return getattr(context, "resumed_at", None) is not None


def _parameter_attr(value):
    """A pipeline parameter as a NetCDF attribute value: numbers stay numbers, booleans
    become the int 0/1, strings stay strings, lists of numbers become arrays; anything else
    is written as JSON text."""
    if isinstance(value, (bool, np.bool_)):
        return int(bool(value))
    if isinstance(value, (str, numbers.Real)):
        return value
    if isinstance(value, (list, tuple)) and value and all(
            isinstance(v, numbers.Real) for v in value):
        return [int(v) if isinstance(v, bool) else v for v in value]
    return json.dumps(value)


def global_attributes(context, what: str) -> dict:
    """The CF global attributes of an output file of the run *context* describes."""
    from .. import __version__

    doc = getattr(context, "document", None) or {}
    header = doc.get("pipeline", {})
    name = str(header.get("name", "run"))
    description = str(header.get("description", ""))
    text = getattr(context, "provenance_toml", "") or ""
    try:
        prov = tomllib.loads(text).get("provenance", {}) if text else {}
    except tomllib.TOMLDecodeError:
        prov = {}
    created = prov.get("created") or _time.strftime("%Y-%m-%dT%H:%M:%S%z")
    command = f"pipesph run {doc.get('leaf', name)}"   # what the Python API call amounts to
    command += "".join(f" --with {m}" for m in doc.get("modifiers", []))
    command += "".join(f" --set {k}={v}" for k, v in doc.get("overrides", {}).items())
    # CF history: one line per invocation ("time: command"), from the provenance's history
    lines = []
    for entry in prov.get("history", []):
        if isinstance(entry, dict):
            action = str(entry.get("action", "run"))
            cmd = entry.get("command") or (command if action == "run" else f"pipesph {action}")
            lines.append(f"{entry.get('time', created)}: {cmd} "
                         f"(pipesph {entry.get('pipesph', __version__)})")
    if not lines:
        lines = [f"{created}: {command} (pipesph {__version__})"]
        if _resuming(context):
            lines.append(f"{_time.strftime('%Y-%m-%dT%H:%M:%S%z')}: pipesph resume from the "
                         f"checkpoint of step {context.resumed_at}")
    history = "\n".join(lines)
    versions = ", ".join(f"{k} {prov[k]}" for k in ("python", "numpy", "numba") if k in prov)
    source = (f"pipesph {__version__} (weakly-compressible SPH, "
              f"{getattr(context, 'ndim', 2)}-D, {np.dtype(getattr(context, 'real', 'f8')).name})"
              + (f"; {versions}" if versions else ""))
    title = f"pipesph run {name}: {what}" + (f" ({description})" if description else "")
    attrs = {"Conventions": CONVENTIONS, "title": title, "history": history, "source": source,
             "references": REFERENCES, "pipeline_name": name, "pipeline": text}
    for key, value in (getattr(context, "parameters", None) or {}).items():
        attrs[f"param_{key}"] = _parameter_attr(value)
    return attrs


def _times_check(values) -> str | None:
    return None if all(v >= 0 for v in values) else "a list of times >= 0"


class _Writer(Tool):
    observer = True
    reads_all = True  # a writer records whatever the pipeline computes
    every = Param(int, 1, doc="steps between records (the last step is always recorded)",
                  check=at_least(1))
    times = Param(list, [], item_type=float, units="s",
                  doc="also record at these times; the time loop lands on each exactly",
                  check=_times_check)

    def configure(self):
        self._writer = None
        self._last_step = None
        self._resume_t = None
        self._times = frozenset(self.times)

    def landing_times(self) -> tuple[float, ...]:
        """The times [s] the time loop must land on for this writer."""
        return tuple(self.times)

    def _on_schedule(self, state) -> bool:
        """Whether the state's step is every ``every`` steps or its t one of ``times``."""
        s = state.scalars
        return s.get("step", 0) % self.every == 0 or s.get("t", 0.0) in self._times

    def run(self, a):
        state = a.snapshot()
        if self._due(state):
            self._record(state)

    def wants_state(self, state) -> bool:
        """Whether :meth:`run` records now (a distributed run gathers the particles then)."""
        return self._due(state)

    def _note_resume(self, state):
        """On resume: the checkpoint's record exists; later records are dropped and rewritten.
        A record of the checkpoint's step off the schedule (the last step of an
        interrupted run) is dropped too, so the resumed run has the uninterrupted one's."""
        if _resuming(self.context):
            step = state.scalars.get("step", 0)
            t = float(state.scalars.get("t", 0.0))
            if not self._on_schedule(state):
                self._last_step = None
                self._resume_t = t - 0.5 * float(state.scalars.get("dt", 0.0))
            else:
                self._last_step = step
                self._resume_t = t

    def _due(self, state) -> bool:
        return self._on_schedule(state) and state.scalars.get("step", 0) != self._last_step

    def _path(self, fname):
        out = self.context.out_dir if self.context is not None else None
        return None if out is None else out / fname

    def finish(self, state, ok):
        """Record the last completed step (not after a failure mid-step), then close."""
        step = state.scalars.get("step", 0)
        try:
            if ok and state.n and step != self._last_step:
                self._record(state)
        finally:
            if self._writer is not None:
                self._writer.close()
                self._writer = None


class SeriesOutput(_Writer):
    """Scalar time series to ``<out>/series.nc``: every scalar the pipeline declares.

    Coordinate ``time``; variables carry ``units`` and ``long_name``; integers stay integers
    (``step``, ``n_evals``, booleans as CF flags 0/1 with ``-1`` = not computed yet);
    ``n_evals`` counts the rate evaluations of the scheme since the previous record (the
    analysis' extra evaluation excluded; per step when ``every = 1``; 0 at the first record).
    """

    name = "output.series"
    #: records scalars only: a distributed run gathers no particle field for it
    snapshot_fields = False
    file = Param(str, "series.nc", doc="file name inside the output directory",
                 check=lambda v: plain_file_name(v))
    variables = Param(list, [], item_type=str, doc="scalars to record (empty: all declared)")

    def check_pipeline(self, root):
        self._scalars = _pipeline_scalars(root)
        names = self.variables or [n for n in self._scalars if n not in INTERNAL_SCALARS
                                   and not n.startswith("_") and n != "t"]
        unknown = [n for n in names if n not in self._scalars and n != "n_evals"]
        if unknown:
            raise ValueError(f"key 'variables': no tool in the time loop writes {unknown}")
        self._names = [n for n in names if n != "n_evals"]

    def setup(self, state):
        s = state.scalars
        self._evals_at_last = (s.get("step", 0), s.get("rate_evaluations", 0),
                               s.get("analysis_evaluations", 0))
        self._note_resume(state)

    def _spec(self):
        spec = {}
        for n in self._names:
            var = self._scalars[n]
            long_name = var.doc or n
            if var.dtype == "bool":
                spec[n] = {"units": "1", "long_name": long_name, "dtype": "int32",
                           "none": NONE, "flag_values": [NONE, 0, 1],
                           "flag_meanings": "none false true",
                           "comment": f"{NONE} (none): not computed yet (before the first step)"}
            elif var.dtype == "int64":
                spec[n] = {"units": var.units or "1", "long_name": long_name, "dtype": "int32"}
                if n != "step":  # the step is always known; other counters may not be yet
                    spec[n].update(none=NONE, valid_min=0,
                                   comment=f"{NONE}: not computed yet (before the first step)")
            else:
                spec[n] = {"units": var.units or "1", "long_name": long_name,
                           "dtype": "float64"}
        spec["n_evals"] = {"units": "1", "dtype": "int32",
                           "long_name": "rate evaluations of the scheme since the previous "
                                        "record (the analysis' excluded)"}
        return spec

    def _record(self, state):
        path = self._path(self.file)
        if path is None:
            return
        if self._writer is None:
            if self._resume_t is not None and path.exists():
                self._writer = SeriesWriter.open_existing(path, after_time=self._resume_t)
            else:
                self._writer = SeriesWriter(path, self._spec(),
                                            global_attributes(self.context, "time series"))
        s = state.scalars
        values = {n: (int(s[n]) if isinstance(s[n], (bool, np.bool_)) else s[n])
                  for n in self._names if n in s}
        evals = (s.get("step", 0), s.get("rate_evaluations", 0), s.get("analysis_evaluations", 0))
        values["n_evals"] = max(0, int((evals[1] - self._evals_at_last[1])
                                       - (evals[2] - self._evals_at_last[2])))
        if evals[0] == self._evals_at_last[0]:
            values["n_evals"] = 0   # no step since the last record (the initial one)
        self._evals_at_last = evals
        self._writer.append(float(s.get("t", 0.0)), values)
        self._last_step = s.get("step", 0)


class _SnapshotWriter(_Writer):
    """What the particle writers share: the fields, sorted by ``id``."""

    fields = Param(list, [], item_type=str,
                   doc="fields to record, vectors split into x, y, z / u, v, w (empty: r, u, "
                       "rho, p, m and e_gradgamma where the pipeline computes them)")
    every = Param(int, 10, doc="steps between snapshots (the last step is always recorded)",
                  check=at_least(1))

    def setup(self, state):
        self._note_resume(state)

    def check_pipeline(self, root):
        self._decl = {}
        from ..engine.build import walk

        for tool in walk(root):
            for var in tool.outputs():
                if isinstance(var, Field):
                    self._decl.setdefault(var.name, var)
        unknown = [f for f in self.fields if f not in self._decl]
        if unknown:
            raise ValueError(f"key 'fields': no tool writes {unknown}")
        self._fields = [f for f in (list(self.fields) or
                                    [f for f in DEFAULT_FIELDS if f in self._decl]) if f != "id"]

    def _sorted_fields(self, state):
        """``{name: (array in id order, declaration)}`` and the sorted ids."""
        ids = state.fields.get("id")
        order = np.argsort(ids, kind="stable") if ids is not None else None
        sorted_ids = ids[order] if ids is not None else np.arange(state.n)
        out = {}
        for name in self._fields:
            var = self._decl[name]
            arr = state.fields.get(name)
            if arr is None:  # not written yet (e.g. analysis fields at t = 0)
                fill = np.nan if var.initial is None else var.initial
                arr = np.full(var.shape(state.n, state.ndim), fill)
            elif order is not None:
                arr = arr[order]
            if name == "r":
                arr = wrapped_positions(arr, state.box)
            out[name] = (arr, var)
        return out, sorted_ids


def wrapped_positions(r: np.ndarray, box) -> np.ndarray:
    """The positions as the writers record them: wrapped into [lo, hi) on the periodic axes.

    The state keeps r as the scheme integrates it (``r = r_n + dt Dr/Dt`` from the step's
    start, which the neighbour search wraps only for its own evaluations), so a particle
    that crosses a periodic side drifts out of the box in the state; the outputs show it
    where it is. Returns ``r`` itself when nothing is periodic or nothing is outside."""
    per = np.asarray(box.periodic, dtype=bool) if box is not None else None
    if per is None or not per.any() or not len(r):
        return r
    lo, hi = np.asarray(box.lo, dtype=float), np.asarray(box.hi, dtype=float)
    if np.all((r[:, per] >= lo[per]) & (r[:, per] < hi[per])):
        return r
    from ..neighbours.cell_list import wrap_periodic

    out = np.array(r, copy=True)
    wrap_periodic(out, per, lo, hi)
    return out


#: ``kind`` in particles.nc: one value per particle, CF flags (select the fluid with
#: ``ds.where(ds.kind == 0)``)
KIND_SPEC = {"units": "1", "long_name": "particle kind", "dtype": "int32", "per": "static",
             "flag_values": list(KINDS.values()), "flag_meanings": " ".join(KINDS)}


def sorted_kind(state) -> np.ndarray:
    """``kind`` (N,) in the writers' order (sorted by ``id``); all fluid when absent."""
    kind = state.fields.get("kind")
    if kind is None:
        return np.zeros(state.n, dtype=np.int32)
    ids = state.fields.get("id")
    return np.asarray(kind if ids is None else kind[np.argsort(ids, kind="stable")], np.int32)


class ParticleOutput(_SnapshotWriter):
    """Particle snapshots to ``<out>/particles.nc``: dims (time, particle), original order.

    Vectors are split into components (``x, y`` (``, z`` in 3-D) for ``r``, ``u, v``
    (``, w``) for ``u``, ``<name>_x`` otherwise), each with a long_name "..., x component";
    the positions carry the CF ``axis`` (``X``, ``Y``, ``Z``); ``id(particle)`` holds the
    particle numbers (rows are sorted by it) and ``step(time)`` the step of each snapshot.
    """

    name = "output.particles"
    file = Param(str, "particles.nc", doc="file name inside the output directory",
                 check=lambda v: plain_file_name(v))

    def _columns(self, state):
        cols = {}
        fields, ids = self._sorted_fields(state)
        for name, (arr, var) in fields.items():
            doc = var.doc or name
            if arr.ndim == 2:
                labels = COMPONENTS.get(name, tuple(f"{name}_{c}" for c in "xyz"))
                for k in range(arr.shape[1]):
                    cols[labels[k]] = (arr[:, k], var, f"{doc}, {'xyz'[k]} component")
            else:
                cols[name] = (arr, var, doc)
        return cols, ids

    def _record(self, state):
        path = self._path(self.file)
        if path is None or not state.n:
            return
        cols, ids = self._columns(state)
        if self._writer is None:
            if self._resume_t is not None and path.exists():
                self._writer = ParticleWriter.open_existing(path, after_time=self._resume_t)
            else:
                spec = {k: {"units": v.units or "1", "long_name": long_name}
                        for k, (_, v, long_name) in cols.items()}
                for k, (_, v, _) in cols.items():
                    if v.name == "r":
                        spec[k]["axis"] = POSITION_AXES[k]
                spec["step"] = {"units": "1", "long_name": "completed time steps",
                                "dtype": "int32", "per": "record"}
                spec["id"] = {"units": "1", "long_name": "original particle number",
                              "dtype": "int32", "per": "static"}
                spec["kind"] = KIND_SPEC
                self._writer = ParticleWriter(
                    path, state.n, spec, global_attributes(self.context, "particle snapshots"),
                    dtype=state.real.name,
                    static={"id": ids, "kind": sorted_kind(state)})
        values = {k: arr for k, (arr, _, _) in cols.items()}
        values["step"] = int(state.scalars.get("step", 0))
        self._writer.append(float(state.scalars.get("t", 0.0)), values)
        self._last_step = state.scalars.get("step", 0)


class VtkHdfOutput(_SnapshotWriter):
    """Particle snapshots for ParaView: ``<out>/particles.vtkhdf``, every time step in one file.

    A temporal VTKHDF PolyData (VTK >= 9.3, ParaView >= 5.12 open it natively): one vertex
    per particle at ``r`` (z = 0 in 2-D), the fields of ``particles.nc`` as point arrays
    (vectors as 3-component arrays: ``u`` holds particles.nc's ``u, v``), the array ``id``,
    rows sorted by ``id`` as in particles.nc. Crash-safe and resumable like the NetCDF files
    (see :mod:`pipesph.io.vtkhdf`); enable it with ``--with pipesph:modifiers/paraview.toml``.
    """

    name = "output.vtkhdf"
    file = Param(str, "particles.vtkhdf", doc="file name inside the output directory",
                 check=lambda v: plain_file_name(v))
    fields = Param(list, [], item_type=str,
                   doc="fields to record, vectors as 3-component arrays, the positions r as the "
                       "points (empty: r, u, rho, p, m and e_gradgamma where the pipeline "
                       "computes them)")

    def check_pipeline(self, root):
        super().check_pipeline(root)
        from ..engine.build import walk
        from .control import TimeLoop

        self._t_end = max((loop.t_end for loop in walk(root) if isinstance(loop, TimeLoop)),
                          default=0.0)
        if "r" not in self._fields:  # the positions are the points
            self._fields.insert(0, "r")

    def _capacity(self, state) -> int:
        """Steps of room the file starts with: the run's snapshots if known, else 8."""
        dt, t = float(state.scalars.get("dt", 0.0)), float(state.scalars.get("t", 0.0))
        if self._t_end > t and dt > 0:
            return int(min(max((self._t_end - t) / dt / self.every + len(self.times) + 3, 8),
                           4096))
        return 8

    def _record(self, state):
        from ..io.vtkhdf import VtkHdfWriter

        path = self._path(self.file)
        if path is None or not state.n:
            return
        fields, ids = self._sorted_fields(state)
        points = fields["r"][0]
        values = {name: arr for name, (arr, _) in fields.items() if name != "r"}
        if self._writer is None:
            if self._resume_t is not None and path.exists():
                self._writer = VtkHdfWriter.open_existing(path, after_time=self._resume_t)
            else:
                arrays = {name: {"components": 3 if arr.ndim == 2 else 1,
                                 "dtype": arr.dtype if arr.dtype.kind == "i" else state.real}
                          for name, arr in values.items()}
                arrays["id"] = {"dtype": "int64", "static": True}
                arrays["kind"] = {"dtype": "int32", "static": True}
                attrs = global_attributes(self.context, "particle snapshots (VTKHDF)")
                attrs.pop("Conventions")  # an HDF5 file, not NetCDF
                self._writer = VtkHdfWriter(path, state.n, arrays, attrs, dtype=state.real,
                                            static_values={"id": ids,
                                                           "kind": sorted_kind(state)},
                                            capacity=self._capacity(state))
        self._writer.append(float(state.scalars.get("t", 0.0)), points, values)
        self._last_step = state.scalars.get("step", 0)


class CheckpointOutput(Tool):
    """Checkpoint (full state + resolved pipeline, HDF5) every ``every`` steps, every
    ``every_seconds`` of wall-clock time, at the end and when SIGINT/SIGTERM stop the run.

    ``pipesph resume DIR`` continues from it; a resumed run repeats the uninterrupted one bit
    for bit (same thread count), whichever step the checkpoint holds. Written atomically: a
    kill never corrupts the last one.
    """

    name = "output.checkpoint"
    reads_all = True
    every = Param(int, 100, doc="steps between checkpoints (and always at the end)",
                  check=at_least(1))
    every_seconds = Param(float, 300.0, units="s",
                          doc="also checkpoint once this much wall-clock time has passed since "
                              "the last one (0: by steps only)",
                          check=lambda v: None if v >= 0 else "a value >= 0")
    file = Param(str, "checkpoint.h5", doc="file name inside the output directory",
                 check=lambda v: plain_file_name(v))

    def configure(self):
        self._last_step = None
        self._last_wall = None

    def setup(self, state):
        import time

        self._last_wall = time.monotonic()
        if _resuming(self.context):
            self._last_step = state.scalars.get("step", 0)

    def run(self, a):
        state = a.snapshot()
        if self.wants_state(state):
            self._save(state)

    def wants_state(self, state) -> bool:
        """Whether a checkpoint is due: every ``every`` steps, or ``every_seconds`` late."""
        import time

        step = state.scalars.get("step", 0)
        if step == self._last_step:
            return False
        late = (self.every_seconds > 0 and self._last_wall is not None
                and time.monotonic() - self._last_wall >= self.every_seconds)
        return step % self.every == 0 or late

    def _save(self, state):
        import time

        out = self.context.out_dir if self.context is not None else None
        if out is None:
            return
        from ..io.checkpoint import save_checkpoint

        save_checkpoint(out / self.file, state, getattr(self.context, "provenance_toml", ""))
        self._last_step = state.scalars.get("step", 0)
        self._last_wall = time.monotonic()

    def finish(self, state, ok):
        if ok and state.n and state.scalars.get("step", 0) != self._last_step:
            self._save(state)
