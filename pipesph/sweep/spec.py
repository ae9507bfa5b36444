"""Sweep files: reading, expanding into points, checking every point before anything runs.

A sweep file names a base pipeline, fixed overrides and the axes that vary::

    [sweep]
    pipeline = "pipesph:implicit_midpoint.toml"   # or an axis "pipeline"
    [set]                 # fixed overrides (as --set)
    nx = 40
    [axes]                # a product of these (one dimension each)
    courant = [0.1, 0.5, 1.0]
    solver = ["bell", "anderson"]
    [zip]                 # equal-length lists that vary together: one dimension
    iterations = [10, 30]
    tolerance = [1e-4, 1e-8]

Also: ``[zip.NAME]`` (a named group of equal-length lists), ``[[zip.NAME]]`` (a list of
configurations, each a table of values; keys an entry leaves out keep the pipeline's value;
an optional ``label`` names it) and ``[reference]`` (a run the others' final velocity is
compared with). The axes ``pipeline`` (pipeline files) and ``modifiers`` (modifier files, a
string or a list per value; ``[]`` for none) vary the files instead of parameters.
See docs/sweeps.md.
"""
from __future__ import annotations

import itertools
import math
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..engine.edits import did_you_mean
from ..engine.errors import PipelineError
from ..engine.references import is_reference, source_of

TOP_LEVEL = ("sweep", "set", "axes", "zip", "reference")
SWEEP_KEYS = ("pipeline", "modifiers", "name", "description", "threads", "workers", "warm_up",
              "sample_t", "out")
REFERENCE_KEYS = ("pipeline", "modifiers", "set")
FILE_AXES = ("pipeline", "modifiers")
LABEL = "label"
_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
_UNSAFE = re.compile(r"[^A-Za-z0-9._+=,-]")


@dataclass
class Dim:
    """One dimension of the sweep: a product axis (one key) or a zip group (several)."""

    name: str
    keys: list[str]
    entries: list[dict]          # per index: {key: value as written}
    where: str                   # the table, for messages: "axes", "zip", "zip.NAME"
    labels: list[str] | None = None   # [[zip.NAME]] groups: the index coordinate

    @property
    def size(self) -> int:
        return len(self.entries)

    def key_of(self, key: str, index: int | None = None) -> str:
        if self.where.startswith("zip.") and self.labels is not None:
            if index is None:  # the first entry that sets it
                index = next((i for i, e in enumerate(self.entries) if key in e), None)
            return f"{self.where}[{index}].{key}" if index is not None else f"{self.where}.{key}"
        return f"{self.where}.{key}"


@dataclass
class Point:
    """One run of the sweep."""

    name: str
    index: tuple[int, ...]
    values: dict                 # what the axes set for this point, as written
    pipeline: str                # as written
    modifiers: list[str]         # as written (fixed ones first)
    overrides: dict
    run_pipeline: str            # absolute path or MODULE:PATH, as the worker opens it
    run_modifiers: list[str]
    parameters: dict = field(default_factory=dict)   # resolved values (after the check)
    is_reference: bool = False

    @property
    def spec(self) -> dict:
        """What identifies the run (saved in its status file; JSON)."""
        return {"pipeline": self.run_pipeline, "modifiers": list(self.run_modifiers),
                "overrides": dict(self.overrides)}


@dataclass
class Sweep:
    path: Path
    display: str
    text: str
    name: str
    description: str
    pipeline: str | None
    modifiers: list[str]
    fixed: dict
    dims: list[Dim]
    points: list[Point]
    reference: Point | None = None
    threads: int | None = None
    workers: int | None = None
    warm_up: bool = False
    sample_t: list[float] = field(default_factory=list)
    out: str | None = None
    coords: dict = field(default_factory=dict)   # name -> (dim, values, attrs)
    warnings: list[str] = field(default_factory=list)

    @property
    def shape(self) -> tuple[int, ...]:
        return tuple(d.size for d in self.dims)

    def default_out(self) -> Path:
        return Path(self.out) if self.out else Path("runs") / "sweeps" / self.name


# --- reading ---------------------------------------------------------------------------------

def read_sweep(path, overrides: dict | None = None, check: bool = True) -> Sweep:
    """Read a sweep file, expand its points and (``check``) load every point's pipeline."""
    display = str(path)
    try:
        path = source_of(display).path   # a file, or MODULE:PATH (pipesph:sweeps/...)
    except PipelineError as exc:
        raise PipelineError(exc.detail, file=display) from None
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise PipelineError("sweep file does not exist", file=display) from None
    except IsADirectoryError:
        raise PipelineError("expected a sweep file, got a folder", file=display) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise PipelineError(f"cannot read the sweep file: {exc}", file=display) from None
    try:
        raw = tomllib.loads(text.lstrip("\ufeff"))
    except tomllib.TOMLDecodeError as exc:
        raise PipelineError(f"invalid TOML: {exc}", file=display) from None
    sweep = _parse(raw, path, display, text, overrides or {})
    if check:
        check_points(sweep)
    return sweep


def _err(sweep_file: str, key: str, message: str) -> PipelineError:
    return PipelineError(message, file=sweep_file, key=key)


def _parse(raw: dict, path: Path, display: str, text: str, cli_set: dict) -> Sweep:
    for key in raw:
        if key not in TOP_LEVEL:
            raise _err(display, key, f"unknown table; expected one of {', '.join(TOP_LEVEL)}"
                       f"{did_you_mean(key, TOP_LEVEL)}")
        if not isinstance(raw[key], dict):
            raise _err(display, key, f"expected a table ([{key}])")
    head = raw.get("sweep", {})
    for key in head:
        if key not in SWEEP_KEYS:
            raise _err(display, f"sweep.{key}", f"unknown key; expected one of "
                       f"{', '.join(SWEEP_KEYS)}{did_you_mean(key, SWEEP_KEYS)}")
    pipeline = head.get("pipeline")
    if pipeline is not None and (not isinstance(pipeline, str) or not pipeline):
        raise _err(display, "sweep.pipeline", f"expected a pipeline file or MODULE:PATH, got "
                   f"{pipeline!r}")
    modifiers = _modifier_value(head.get("modifiers", []), display, "sweep.modifiers")
    name = head.get("name", path.stem)
    if not isinstance(name, str) or not _UNSAFE.sub("", name) == name or not name or \
            name in (".", ".."):
        raise _err(display, "sweep.name", f"expected a plain name (letters, digits, . _ - +), "
                   f"got {name!r}")
    description = head.get("description", "")
    if not isinstance(description, str):
        raise _err(display, "sweep.description", f"expected a string, got {description!r}")
    threads = _positive_int(head.get("threads"), display, "sweep.threads")
    workers = _positive_int(head.get("workers"), display, "sweep.workers")
    warm_up = head.get("warm_up", False)
    if not isinstance(warm_up, bool):
        raise _err(display, "sweep.warm_up", f"expected true or false, got {warm_up!r}")
    sample_t = head.get("sample_t", [])
    if not isinstance(sample_t, list) or not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
            and v >= 0 for v in sample_t):
        raise _err(display, "sweep.sample_t", f"expected a list of times in s (numbers >= 0), "
                   f"got {sample_t!r}")
    out = head.get("out")
    if out is not None and (not isinstance(out, str) or not out):
        raise _err(display, "sweep.out", f"expected a folder name, got {out!r}")

    fixed = dict(raw.get("set", {}))
    for key, value in fixed.items():
        _check_name(key, display, f"set.{key}")
        if key in FILE_AXES:
            raise _err(display, f"set.{key}", f"'{key}' is not a parameter: set it in [sweep] "
                       f"(or make it an axis)")
        _check_scalar(value, display, f"set.{key}")
    for key, value in cli_set.items():
        _check_scalar(value, display, f"--set {key}")
        fixed[key] = value

    dims = _dims(raw, display)
    seen: dict[str, str] = {}   # key -> the axis that varies it ("axes.courant")
    for dim in dims:
        for key in dim.keys:
            if key in seen:
                raise _err(display, dim.key_of(key), f"'{key}' is set on two axes, "
                           f"'{seen[key]}' and '{dim.key_of(key)}': expected each parameter "
                           f"on one axis only (remove one; to vary it together with other "
                           f"axes, put them in one zip group)")
            seen[key] = dim.key_of(key)
            if key in fixed:
                raise _err(display, dim.key_of(key), f"'{key}' is both fixed ([set] or --set) "
                           f"and an axis")
    names = [d.name for d in dims]
    for dim in dims:
        if names.count(dim.name) > 1 or (dim.name in seen and dim.keys != [dim.name]):
            raise _err(display, dim.where, f"dimension name '{dim.name}' is used twice (name "
                       f"the zip group differently)")
    if pipeline is None and "pipeline" not in seen:
        raise _err(display, "sweep.pipeline", "missing: name the base pipeline (a file or "
                   "MODULE:PATH), or make 'pipeline' an axis")

    sweep = Sweep(path=path, display=display, text=text, name=name, description=description,
                  pipeline=pipeline, modifiers=modifiers, fixed=fixed, dims=dims, points=[],
                  threads=threads, workers=workers, warm_up=warm_up,
                  sample_t=[float(v) for v in sample_t], out=out)
    sweep.points = _expand(sweep)
    if "reference" in raw:
        sweep.reference = _reference(sweep, raw["reference"])
    return sweep


def _positive_int(value, display, key):
    if value is None:
        return None
    if not isinstance(value, int) or isinstance(value, bool) or value < 1:
        raise _err(display, key, f"expected a positive integer, got {value!r}")
    return value


def _check_name(key: str, display: str, where: str) -> None:
    if not _NAME.match(key):
        raise _err(display, where, f"expected a parameter name (letters, digits, _), got {key!r}")


def _check_scalar(value, display: str, where: str) -> None:
    if isinstance(value, (dict, list)):
        raise _err(display, where, f"expected a number, string or boolean, got {value!r}")
    if isinstance(value, float) and not math.isfinite(value):
        raise _err(display, where, f"expected a finite number, got {value!r}")


def _modifier_value(value, display: str, where: str) -> list[str]:
    if isinstance(value, str):
        return [value] if value else []
    if isinstance(value, list) and all(isinstance(v, str) and v for v in value):
        return list(value)
    raise _err(display, where, f"expected a modifier file or a list of them, got {value!r}")


def _kind(value) -> str:
    if isinstance(value, bool):
        return "true or false"
    if isinstance(value, (int, float)):
        return "a number"
    if isinstance(value, str):
        return "a string"
    return type(value).__name__


def _axis_values(key: str, values, display: str, where: str) -> list:
    """Check one axis' list of values; returns them (modifiers normalised to lists)."""
    if not isinstance(values, list):
        raise _err(display, where, f"expected a list of values, got {values!r}")
    if not values:
        raise _err(display, where, "empty axis: expected a list of at least one value")
    out = []
    for value in values:
        out.append(_one_value(key, value, display, where))
    _check_kinds(key, out, display, where)
    seen = []
    for value in out:
        if value in seen:
            raise _err(display, where, f"value {value!r} appears twice")
        seen.append(value)
    return out


def _one_value(key: str, value, display: str, where: str):
    if key == "pipeline":
        if not isinstance(value, str) or not value:
            raise _err(display, where, f"value {value!r}: expected a pipeline file or "
                       f"MODULE:PATH")
        return value
    if key == "modifiers":
        try:
            return _modifier_value(value, display, where)
        except PipelineError:
            raise _err(display, where, f"value {value!r}: expected a modifier file, a list of "
                       f"them, or [] for none") from None
    if isinstance(value, (dict, list)):
        raise _err(display, where, f"value {value!r}: expected a number, string or boolean")
    if isinstance(value, float) and not math.isfinite(value):
        raise _err(display, where, f"value {value!r}: expected a finite number")
    return value


def _check_kinds(key: str, values: list, display: str, where: str) -> None:
    if key in FILE_AXES or not values:
        return
    first = _kind(values[0])
    for value in values[1:]:
        if _kind(value) != first:
            raise _err(display, where, f"value {value!r}: expected {first} like the axis' "
                       f"first value {values[0]!r} (one type per axis)")


def _dims(raw: dict, display: str) -> list[Dim]:
    dims: list[Dim] = []
    axes = raw.get("axes", {})
    for key, values in axes.items():
        _check_name(key, display, f"axes.{key}")
        vals = _axis_values(key, values, display, f"axes.{key}")
        dims.append(Dim(key, [key], [{key: v} for v in vals], "axes"))
    zipped = raw.get("zip", {})
    plain = {k: v for k, v in zipped.items() if isinstance(v, list) and
             not (v and all(isinstance(e, dict) for e in v))}
    if plain:
        dims.append(_zip_lists(plain, "zip", None, display))
    for key, value in zipped.items():
        if key in plain:
            continue
        _check_name(key, display, f"zip.{key}")
        if isinstance(value, dict):
            dims.append(_zip_lists(value, f"zip.{key}", key, display))
        elif isinstance(value, list):
            dims.append(_zip_entries(value, key, display))
        else:
            raise _err(display, f"zip.{key}", f"expected a list of values, a [zip.{key}] table "
                       f"of lists or [[zip.{key}]] tables, got {value!r}")
    return dims


def _zip_lists(table: dict, where: str, name: str | None, display: str) -> Dim:
    if not table:
        raise _err(display, where, "empty zip group: expected equal-length lists")
    lists = {}
    for key, values in table.items():
        _check_name(key, display, f"{where}.{key}")
        if not isinstance(values, list):
            raise _err(display, f"{where}.{key}", f"expected a list of values, got {values!r}")
        if not values:
            raise _err(display, f"{where}.{key}", "empty axis: expected a list of at least one "
                       "value")
        lists[key] = [_one_value(key, v, display, f"{where}.{key}") for v in values]
        _check_kinds(key, lists[key], display, f"{where}.{key}")
    lengths = {k: len(v) for k, v in lists.items()}
    if len(set(lengths.values())) > 1:
        first = next(iter(lengths))
        for key, n in lengths.items():
            if n != lengths[first]:
                plural = "s" if n != 1 else ""
                raise _err(display, f"{where}.{key}", f"{n} value{plural}, but '{first}' has "
                           f"{lengths[first]}: the lists of a zip group vary together and need "
                           f"equal lengths ({', '.join(f'{k} {v}' for k, v in lengths.items())})")
    n = next(iter(lengths.values()))
    entries = [{k: lists[k][i] for k in lists} for i in range(n)]
    for i, entry in enumerate(entries):
        if entry in entries[:i]:
            raise _err(display, where, f"entry {i} ({_describe(entry)}) appears twice")
    keys = list(lists)
    return Dim(name or "_".join(keys), keys, entries, where)


def _zip_entries(items: list, name: str, display: str) -> Dim:
    where = f"zip.{name}"
    keys: list[str] = []
    entries, labels = [], []
    for i, item in enumerate(items):
        if not isinstance(item, dict):
            raise _err(display, f"{where}[{i}]", f"expected a table, got {item!r}")
        entry = {}
        for key, value in item.items():
            if key == LABEL:
                if not isinstance(value, str) or not value:
                    raise _err(display, f"{where}[{i}].{key}", f"expected a string, got "
                               f"{value!r}")
                continue
            _check_name(key, display, f"{where}[{i}].{key}")
            entry[key] = _one_value(key, value, display, f"{where}[{i}].{key}")
            if key not in keys:
                keys.append(key)
        entries.append(entry)
        labels.append(item.get(LABEL))
    if not entries:
        raise _err(display, where, "empty zip group: expected at least one [[zip.NAME]] table")
    for key in keys:
        present = [e[key] for e in entries if key in e]
        _check_kinds(key, present, display, f"{where}.{key}")
    given = [lab for lab in labels if lab is not None]
    if given and len(given) != len(labels):
        i = labels.index(None)
        raise _err(display, f"{where}[{i}]", "missing 'label': label every entry or none")
    if not given:
        labels = [",".join(_part(k, e[k]) for k in e) or "base" for e in entries]
    for i, lab in enumerate(labels):
        if lab in labels[:i]:
            raise _err(display, f"{where}[{i}]", f"entry {i} ({lab!r}) appears twice")
    return Dim(name, keys, entries, where, labels=labels)


def _describe(entry: dict) -> str:
    return ", ".join(f"{k} = {v!r}" for k, v in entry.items())


# --- points ----------------------------------------------------------------------------------

def format_value(key: str, value) -> str:
    """A value as it appears in a point name."""
    if key == "pipeline":
        return _stem(value)
    if key == "modifiers":
        return "+".join(_stem(v) for v in value) or "none"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    return str(value)


def _stem(name: str) -> str:
    return Path(str(name).split(":")[-1]).with_suffix("").name


def _part(key: str, value) -> str:
    return f"{key}={format_value(key, value)}"


def safe_name(text: str) -> str:
    """Filesystem-safe: letters, digits and ``. _ + = , -``; others become ``_``."""
    text = _UNSAFE.sub("_", text).strip(".") or "point"
    if len(text) > 200:
        import hashlib

        text = text[:180] + "~" + hashlib.sha1(text.encode()).hexdigest()[:10]
    return text


def _resolve_file(name: str, base: Path) -> str:
    """Where the worker finds the file: a reference as is, a path made absolute (relative to
    the sweep file's folder)."""
    if is_reference(name):
        return name
    path = Path(name)
    if not path.is_absolute():
        path = base / path
    return str(path.resolve())


def _expand(sweep: Sweep) -> list[Point]:
    base = sweep.path.parent
    points = []
    for index in itertools.product(*(range(d.size) for d in sweep.dims)):
        values, parts = {}, []
        for dim, i in zip(sweep.dims, index):
            entry = dim.entries[i]
            values.update(entry)
            if dim.labels is not None:
                parts.append(f"{dim.name}={dim.labels[i]}")
            else:
                parts += [_part(k, v) for k, v in entry.items()]
        pipeline = values.get("pipeline", sweep.pipeline)
        modifiers = sweep.modifiers + [m for m in values.get("modifiers", [])
                                       if m not in sweep.modifiers]
        overrides = {**sweep.fixed, **{k: v for k, v in values.items() if k not in FILE_AXES}}
        name = safe_name(",".join(parts) or sweep.name)
        points.append(Point(name, index, values, pipeline, modifiers, overrides,
                            _resolve_file(pipeline, base),
                            [_resolve_file(m, base) for m in modifiers]))
    names = [p.name for p in points]
    if len(set(names)) != len(names):  # two values that only differ in unsafe characters
        import hashlib

        for p in points:
            if names.count(p.name) > 1:
                tag = hashlib.sha1(repr(sorted(p.values.items())).encode()).hexdigest()[:8]
                p.name = safe_name(f"{p.name}~{tag}")
    return points


def _reference(sweep: Sweep, table: dict) -> Point:
    d = sweep.display
    for key in table:
        if key not in REFERENCE_KEYS:
            raise _err(d, f"reference.{key}", f"unknown key; expected one of "
                       f"{', '.join(REFERENCE_KEYS)}{did_you_mean(key, REFERENCE_KEYS)}")
    pipeline = table.get("pipeline", sweep.pipeline)
    if not isinstance(pipeline, str) or not pipeline:
        raise _err(d, "reference.pipeline", f"expected a pipeline file or MODULE:PATH, got "
                   f"{pipeline!r}")
    modifiers = _modifier_value(table.get("modifiers", sweep.modifiers), d,
                                "reference.modifiers")
    extra = table.get("set", {})
    if not isinstance(extra, dict):
        raise _err(d, "reference.set", f"expected a table of NAME = VALUE, got {extra!r}")
    for key, value in extra.items():
        _check_scalar(value, d, f"reference.set.{key}")
    base = sweep.path.parent
    return Point("reference", (), {}, pipeline, modifiers, {**sweep.fixed, **extra},
                 _resolve_file(pipeline, base), [_resolve_file(m, base) for m in modifiers],
                 is_reference=True)


# --- checking --------------------------------------------------------------------------------

def _load(pipeline: str, overrides: dict, modifiers: list[str]):
    from ..api import load

    return load(pipeline, overrides, modifiers=modifiers)


def check_points(sweep: Sweep) -> None:
    """Load (compose and check) every point's pipeline, as ``pipesph check`` would; the first
    error names the sweep file, the axis and the value. Fills the coordinates."""
    from ..engine.pipeline_parameters import parameter_values

    warnings: list[str] = []
    first: dict[tuple, Any] = {}
    for point in ([sweep.reference] if sweep.reference else []) + sweep.points:
        try:
            pipeline = _load(point.run_pipeline, point.overrides, point.run_modifiers)
        except PipelineError as exc:
            raise _blame(sweep, point, exc) from None
        point.parameters = parameter_values(pipeline.document)
        key = (point.run_pipeline, tuple(point.run_modifiers))
        first.setdefault(key, pipeline)
        for line in pipeline.document.get("warnings", []):
            if line not in warnings:
                warnings.append(line)
    sweep.warnings = warnings
    sweep.coords = _coordinates(sweep, first)


def _blame(sweep: Sweep, point: Point, exc: PipelineError) -> PipelineError:
    """Turn a point's load error into one naming the sweep file, the axis and the value."""
    d = sweep.display
    if point.is_reference:
        named = _set_name(exc)
        key = "reference"
        if named is not None and named not in sweep.fixed:
            key = f"reference.set.{named}"
        elif named is not None:
            key = f"set.{named}"
        return _err(d, key, f"{_detail(exc, named)} (reference run: {point.pipeline})")
    dim_of = {k: dim for dim in sweep.dims for k in dim.keys}
    idx_of = {dim.name: i for dim, i in zip(sweep.dims, point.index)}

    def axis_error(key):
        dim = dim_of[key]
        value = point.values[key]
        shown = point.pipeline if key == "pipeline" else value
        return _err(d, dim.key_of(key, idx_of[dim.name]), f"value {shown!r}: {_detail(exc, key)}")

    named = _set_name(exc)
    if named is not None:
        if named in point.values:
            return axis_error(named)
        if named in sweep.fixed:
            return _err(d, f"set.{named}", f"value {sweep.fixed[named]!r}: {_detail(exc, named)}")
    # isolate: the fixed settings alone, then each axis value added on its own
    fixed_mods = [m for m in point.run_modifiers]
    try:
        _load(point.run_pipeline, sweep.fixed, _fixed_modifiers(sweep, point))
    except PipelineError:
        if "pipeline" in point.values:
            return axis_error("pipeline")
        return _err(d, "sweep.pipeline", f"{_detail(exc)} (pipeline {point.pipeline!r} with the "
                    f"fixed settings)")
    if "modifiers" in point.values:
        try:
            _load(point.run_pipeline, sweep.fixed, fixed_mods)
        except PipelineError:
            return axis_error("modifiers")
    for key in point.values:
        if key in FILE_AXES:
            continue
        try:
            _load(point.run_pipeline, {**sweep.fixed, key: point.values[key]}, fixed_mods)
        except PipelineError:
            return axis_error(key)
    combo = ", ".join(f"{k} = {v!r}" for k, v in point.values.items())
    return _err(d, "axes", f"the combination {combo}: {_detail(exc)}")


def _fixed_modifiers(sweep: Sweep, point: Point) -> list[str]:
    base = sweep.path.parent
    return [_resolve_file(m, base) for m in sweep.modifiers]


def _set_name(exc: PipelineError) -> str | None:
    for text in (exc.key, exc.file):
        if isinstance(text, str) and text.startswith("--set "):
            return text[len("--set "):]
    return None


def _detail(exc: PipelineError, key: str | None = None) -> str:
    """The load error's own message, with where it came from unless that was our --set."""
    detail = exc.detail.replace("\n", " ")
    where = []
    if exc.file and not str(exc.file).startswith("--set"):
        where.append(str(exc.file))
    if exc.tool:
        where.append(f"tool '{exc.tool}'")
    if exc.key and not str(exc.key).startswith("--set"):
        where.append(f"key '{exc.key}'")
    return f"{detail} ({', '.join(where)})" if where else detail


# --- coordinates -----------------------------------------------------------------------------

def _coordinates(sweep: Sweep, pipelines: dict) -> dict:
    """name -> (dim name, values, attrs) for sweep.nc."""
    coords: dict[str, tuple] = {}
    by_index = {p.index: p for p in sweep.points}
    for k, dim in enumerate(sweep.dims):
        if dim.labels is not None:
            coords[dim.name] = (dim.name, list(dim.labels),
                                {"long_name": f"configuration ({dim.where})"})
        for key in dim.keys:
            values = []
            for i, entry in enumerate(dim.entries):
                if key in entry:
                    values.append(entry[key])
                    continue
                # a [[zip.NAME]] entry that leaves the key out: the point's own value
                index = tuple(i if j == k else 0 for j in range(len(sweep.dims)))
                point = by_index[index]
                if key == "pipeline":
                    values.append(point.pipeline)
                elif key == "modifiers":
                    values.append([])
                else:
                    values.append(point.parameters.get(key))
            coords[key] = (dim.name, _coordinate_values(key, values),
                           _attrs(key, pipelines))
    return coords


def _coordinate_values(key: str, values: list) -> list:
    if key == "modifiers":
        return ["+".join(v) if v else "none" for v in values]
    present = [v for v in values if v is not None]
    if present and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in present):
        if all(isinstance(v, int) for v in present) and len(present) == len(values):
            return [int(v) for v in values]
        return [float(v) if v is not None else float("nan") for v in values]
    if present and all(isinstance(v, bool) for v in present) and len(present) == len(values):
        return list(values)
    return ["-" if v is None else (format_value(key, v) if isinstance(v, bool) else str(v))
            for v in values]


def _attrs(key: str, pipelines: dict) -> dict:
    if key == "pipeline":
        return {"long_name": "pipeline file"}
    if key == "modifiers":
        return {"long_name": "modifier files ('+' between them)"}
    for pipeline in pipelines.values():
        found = parameter_doc(pipeline, key)
        if found:
            return found
    return {"long_name": f"parameter {key}"}


def parameter_doc(pipeline, name: str) -> dict:
    """units and long_name of a top-level parameter, from the first tool parameter that takes
    it as ``"$name"``; {} if none does."""
    doc = pipeline.document
    registry = pipeline.context.registry
    target = f"${name}"

    def entries():
        stack = list(doc.get("tools", [])) + [e for b in doc.get("blocks", {}).values()
                                               for e in b]
        while stack:
            entry = stack.pop(0)
            yield entry
            stack.extend(entry.get("body", []))

    for entry in entries():
        if "tool" not in entry:
            continue
        for key, value in entry.items():
            if value != target:
                continue
            try:
                param = registry.tool(entry["tool"]).parameters().get(key)
            except KeyError:
                continue
            if param is not None:
                out = {"long_name": f"{name}: {param.doc}" if param.doc else name}
                if param.units:
                    out["units"] = param.units
                return out
    return {}
