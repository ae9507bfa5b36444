"""Walls with prescribed motion (a piston, a moving wall): position and velocity as
functions of time.

``walls.motion`` runs once with the case: it picks the wall particles (kind != 0) inside
the box ``region_lo``..``region_hi`` at t = 0, keeps their reference positions ``motion_ref = r - d(0)`` and flags
them (``moving`` = 1), puts them at r = motion_ref + d(t0) with u = v(t0), and registers
itself with the state. From then on the executor, after every tool that moves the state
(a scheme's stage or update, the analysis' t*), sets the moving rows to
``r = motion_ref + d(t)``, ``u = v(t)`` at that state's time t = t_n + stage_offset dt
(:attr:`pipesph.engine.tool.Tool.stage_offset`): the stages of every scheme see the walls
where they are at the stage's time, while the schemes themselves never integrate walls.

``displacement`` d(t) [m] and ``velocity`` v(t) [m s-1] are one expression of ``t`` [s] per
axis (numbers, ``t``, ``pi``, ``+ - * / ** %``, ``sqrt exp log sin cos min max abs``), e.g.
a piston stroke ``["0.05 * sin(2 * pi * t)", "0"]`` with ``["0.1 * pi * cos(2 * pi * t)",
"0"]``; the velocity must be the displacement's time derivative (checked at load on a few
times). An empty ``displacement`` (the default) is a surface moving along itself, a lid or
a belt: the particles stay where they are and only their velocity follows v(t), which
should then be tangential to the wall (e.g. a lid spun up over ``T`` s:
``["min(t / T, 1)", "0"]`` with T written out; a velocity across the particles' normals
is warned about). The wall state (pressure, ghost velocity) and the booked wall powers use
u = v(t), the continuity sum ``u_div`` (v(t) or its normal part: walls.state's
``continuity``): ``P_wall_ext`` in series.nc is the work rate of the motion on the fluid.
One ``walls.motion`` per pipeline.
"""
from __future__ import annotations

import warnings

import numpy as np

from pipesph import Field, Param, Tool, vector
from pipesph.engine.errors import PipelineError
from pipesph.engine.expressions import ExpressionError, evaluate

from .state import WALL_NORMAL

MOTION_REF = vector("motion_ref", units="m",
                    doc="reference position of a moving wall particle: r = motion_ref + d(t)")
MOVING = Field("moving", units="1", doc="1 for a wall particle with prescribed motion")

#: times at which the velocity is checked against the displacement's derivative [s]
CHECK_TIMES = (0.0, 0.137, 0.5, 1.3, 3.1)


class MotionWarning(UserWarning):
    """A wall that stays in place has a velocity across its surface."""


def _time_only(t: float):
    """The expressions' name lookup: ``t`` is the time, every other name unknown."""
    def lookup(name: str) -> float:
        if name != "t":
            raise KeyError(name)
        return t
    return lookup


def _function(texts: list[str], key: str):
    """The vector function t -> (d,) of one expression per axis (ValueError naming key)."""
    for k, text in enumerate(texts):
        try:
            evaluate("= " + text, _time_only(0.0))
        except ExpressionError as exc:
            raise ValueError(f"key '{key}[{k}]': {exc}") from None

    def at(t: float) -> np.ndarray:
        lookup = _time_only(t)
        return np.array([float(evaluate("= " + text, lookup)) for text in texts])
    return at


class WallMotion(Tool):
    """Prescribed motion of the wall particles inside ``region_lo``..``region_hi`` (module
    docstring)."""

    name = "walls.motion"
    kinds = ("wall",)
    reads = ("kind", "r", "u", "t", WALL_NORMAL)
    writes = (MOTION_REF, MOVING, "r", "u")
    displacement = Param(list, [], item_type=str, units="m",
                         doc="d(t): one expression of t per axis; r = r(0) - d(0) + d(t) "
                             "([]: the particles stay in place, only u = v(t))")
    velocity = Param(list, item_type=str, units="m s-1",
                     doc="v(t) = d'(t): one expression of t per axis")
    region_lo = Param(list, item_type=float, units="m",
                      doc="lower corner of the box whose wall particles (at t = 0) move")
    region_hi = Param(list, item_type=float, units="m", doc="its upper corner")
    #: the fields :meth:`apply` reads and writes (a scratch copy of the state needs them)
    fields = ("motion_ref", "moving", "r", "u")

    def validate(self):
        d = self.context.ndim
        for key in ("displacement", "velocity"):
            if key == "displacement" and not self.displacement:
                continue  # a surface moving along itself: positions stay
            if len(getattr(self, key)) != d:
                raise ValueError(f"key '{key}': expected {d} expressions (one per axis), got "
                                 f"{len(getattr(self, key))}")
        for key in ("region_lo", "region_hi"):
            if len(getattr(self, key)) != d:
                raise ValueError(f"key '{key}': expected {d} numbers, got "
                                 f"{getattr(self, key)!r}")
        if any(lo > hi for lo, hi in zip(self.region_lo, self.region_hi)):
            raise ValueError(f"keys 'region_lo', 'region_hi': expected region_lo <= region_hi "
                             f"on every axis, got {self.region_lo} and {self.region_hi}")
        self._d = (_function(self.displacement, "displacement") if self.displacement
                   else (lambda t: np.zeros(d)))
        self._v = _function(self.velocity, "velocity")
        for t in CHECK_TIMES if self.displacement else ():
            eps = 1e-6 * max(1.0, t)
            slope = (self._d(t + eps) - self._d(t - eps)) / (2.0 * eps)
            v = self._v(t)
            if np.any(np.abs(slope - v) > 1e-5 * (1.0 + np.abs(v) + np.abs(slope))):
                raise ValueError(f"key 'velocity': expected the time derivative of "
                                 f"'displacement'; at t = {t} s d'(t) = {slope.tolist()}, "
                                 f"velocity gives {v.tolist()}")

    def check_pipeline(self, root):
        """One walls.motion per pipeline: the executor applies one (its ``moving`` rows)."""
        from pipesph.engine.tool import walk

        others = [t.id for t in walk(root) if isinstance(t, WallMotion) and t is not self]
        if others:
            raise ValueError(f"tool {self.id!r}: one walls.motion per pipeline, found also "
                             f"{', '.join(repr(o) for o in others)}; expected a single one "
                             "(its region may hold every moving wall, with one d(t), v(t))")

    def setup(self, state):
        state.resources["wall_motion"] = self  # also on resume (the run below is skipped)

    def run(self, a):
        lo, hi = np.asarray(self.region_lo, float), np.asarray(self.region_hi, float)
        r = a["r"]
        inside = (a["kind"] != 0) & np.all((r >= lo) & (r <= hi), axis=1)
        if a.comm.sum(float(np.count_nonzero(inside))) == 0:
            raise PipelineError(f"no wall particle inside {self.region_lo}..{self.region_hi}"
                                "; expected a region holding the moving walls' particles (an "
                                "input error, found once the particles exist)", tool=self.id,
                                key="region_lo, region_hi")
        if not self.displacement:
            self._warn_if_not_tangential(np.asarray(a["wall_normal"])[inside], a.comm)
        a["moving"] = inside.astype(a["moving"].dtype)
        ref = a["motion_ref"]
        ref[...] = r - self._d(float(a["t"]))
        self.apply_fields(r, a["u"], ref, a["moving"], float(a["t"]))

    def _warn_if_not_tangential(self, normals: np.ndarray, comm) -> None:
        """Warn if v(t) has a part along the normal of a selected particle at a check time:
        particles that stay in place should only move along their surface (counts summed
        over the ranks; every rank calls this)."""
        total = int(comm.sum(float(len(normals))))
        for t in CHECK_TIMES:
            v = self._v(t)
            across = np.abs(normals @ v) > 1e-6 * (1.0 + np.linalg.norm(v))
            n_across = int(comm.sum(float(np.count_nonzero(across))))
            if n_across:
                warnings.warn(f"walls.motion: no 'displacement', but at t = {t} s the velocity "
                              f"{v.tolist()} crosses the surface of {n_across} of the "
                              f"{total} wall particles in 'region_lo'..'region_hi' "
                              "(their normals); a wall that stays in place should move along "
                              "itself only", MotionWarning, stacklevel=2)
                return

    def apply(self, state, t: float) -> None:
        """Put the moving rows of ``state`` where they are at time ``t`` [s]."""
        f = state.fields
        self.apply_fields(f["r"], f["u"], f["motion_ref"], f["moving"], t)

    def apply_fields(self, r, u, ref, moving, t: float) -> None:
        rows = moving > 0.0
        if rows.any():
            r[rows] = ref[rows] + self._d(t).astype(r.dtype)
            u[rows] = self._v(t).astype(u.dtype)

