"""The simulation state: particle fields, scalars, shared resources, and the domain box."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .comm import SERIAL
from .errors import UndeclaredAccess
from .variables import Field, Scalar


@dataclass
class Box:
    """Domain box. ``periodic[a]`` marks a periodic axis of length ``hi[a] - lo[a]``; open axes
    use lo/hi only as a hint (particles may go anywhere). Arrays of shape (ndim,), metres."""

    lo: np.ndarray
    hi: np.ndarray
    periodic: np.ndarray

    @classmethod
    def open(cls, ndim: int) -> Box:
        return cls(np.zeros(ndim), np.ones(ndim), np.zeros(ndim, dtype=bool))

    @property
    def length(self) -> np.ndarray:
        return self.hi - self.lo


@dataclass
class State:
    """Everything a run evolves. ``fields`` hold arrays of shape (N,) or (N, ndim)."""

    ndim: int
    real: np.dtype
    n: int = 0
    fields: dict[str, np.ndarray] = field(default_factory=dict)
    scalars: dict[str, Any] = field(default_factory=dict)
    resources: dict[str, Any] = field(default_factory=dict)
    declarations: dict[str, Any] = field(default_factory=dict)
    box: Box | None = None
    stop_requested: str | None = None

    def __post_init__(self):
        self.real = np.dtype(self.real)
        if self.box is None:
            self.box = Box.open(self.ndim)

    def dtype_of(self, var: Field | Scalar) -> np.dtype:
        return self.real if var.dtype == "real" else np.dtype(var.dtype)

    def ensure_field(self, var: Field) -> np.ndarray:
        """Allocate a declared field (zeros) if it does not exist yet."""
        arr = self.fields.get(var.name)
        if arr is None:
            if self.n == 0 and "kind" not in self.fields:  # (a rank may hold none)
                raise RuntimeError(f"field {var.name!r} written before any particle exists")
            arr = np.zeros(var.shape(self.n, self.ndim), dtype=self.dtype_of(var))
            self.fields[var.name] = arr
        self.declarations.setdefault(var.name, var)
        return arr

    def create_particles(self, n: int) -> None:
        """Set the particle count; every particle starts as fluid (``kind`` 0)."""
        if self.n and self.n != n:
            raise RuntimeError("the particle set already exists")
        self.n = int(n)
        self.fields.setdefault("kind", np.zeros(self.n, dtype=np.int32))

    def wall_rows(self) -> np.ndarray | None:
        """Rows of the particles that are not fluid (``kind`` != 0), None when there are none."""
        kind = self.fields.get("kind")
        if kind is None:
            return None
        rows = np.flatnonzero(kind)
        return rows if rows.size else None

    def reorder(self, order: np.ndarray) -> None:
        """Permute every particle field by ``order`` (new i <- old order[i]): new arrays, C
        contiguous (``np.take`` is 3-4x faster than fancy indexing on (N, d) fields)."""
        for name, arr in self.fields.items():
            self.fields[name] = np.take(arr, order, axis=0)

    def replace_rows(self, keep: np.ndarray, incoming: dict[str, np.ndarray] | None = None
                     ) -> None:
        """Keep the rows ``keep`` of every field and append ``incoming`` (a value for every
        field, same dtypes): the particle set of a process after a domain decomposition or
        a migration."""
        added = 0
        if incoming:
            missing = set(self.fields) - set(incoming)
            if missing:
                raise RuntimeError(f"incoming particles lack the fields {sorted(missing)}")
            added = len(next(iter(incoming.values())))
        for name, arr in self.fields.items():
            kept = arr[keep]
            if added:
                kept = np.concatenate([kept, np.asarray(incoming[name], dtype=arr.dtype)])
            self.fields[name] = np.ascontiguousarray(kept)
        self.n = int(len(keep) + added)


class Access:
    """What a tool sees of the state: only what it declared.

    ``access[name]`` returns a field (read-only view unless written), a scalar value, or a
    resource; ``access[name] = value`` sets a scalar or resource, or copies into a field.
    ``get(name, default)`` and ``has(name)`` answer for declared names whose value may not
    exist yet (a counter's first step). Anything undeclared raises :class:`UndeclaredAccess`,
    through every method. Names touched are recorded in ``touched`` (tests compare them with
    the declarations).

    The engine interface for tools with special roles (each allowed only where the tool's
    class says so, else :class:`UndeclaredAccess`):

    * ``create_particles(n, box)`` -- cases (``creates_particles = True``);
    * ``reorder(order)`` -- the neighbour search (``reorders_particles = True``) permutes every
      field;
    * ``redistribute(keep, incoming)``, ``fields_of_rows(rows)`` -- the domain decomposition
      and migration (``redistributes_particles = True``) move particles between processes;
    * ``execute(child)`` -- blocks run a tool of their own body (time loop observers);
    * ``snapshot()`` -- writers, checkpoints and safety checks (``reads_all = True``) get the
      whole state read-only (they record everything);
    * ``run_on_copy(keep)`` -- blocks with ``scratch = True`` run their body on a copy of the
      state (the fields the body reads, all scalars), then take back every scalar the body
      wrote and the fields named in ``keep`` (in the live particle order); the live particles
      never move.
    """

    __slots__ = ("_state", "tool", "tool_id", "_reads", "_writes", "touched", "_executor")

    def __init__(self, state: State, tool_id: str, reads: dict, writes: dict, tool=None,
                 executor=None):
        self._state, self.tool_id, self._reads, self._writes = state, tool_id, reads, writes
        self.tool, self._executor = tool, executor
        self.touched: set[str] = set()

    @property
    def n(self) -> int:
        return self._state.n

    @property
    def ndim(self) -> int:
        return self._state.ndim

    @property
    def real(self) -> np.dtype:
        return self._state.real

    @property
    def box(self) -> Box:
        return self._state.box

    @property
    def stop_requested(self) -> str | None:
        """The signal name once SIGINT/SIGTERM asked the run to stop (loops honour it)."""
        return self._state.stop_requested

    @property
    def comm(self):
        """The run's communicator (:mod:`pipesph.engine.comm`): reductions across processes,
        the identity in a serial run."""
        context = getattr(getattr(self._executor, "pipeline", None), "context", None)
        return getattr(context, "comm", None) or SERIAL

    def agree_stop(self) -> str | None:
        """The stop request every process agrees on (a time loop calls it once per step, on
        every rank): the signal name of the lowest rank that got one, else None; recorded in
        the state so that the run ends as interrupted on every rank."""
        name = self.comm.first(self._state.stop_requested)
        if name is not None:
            self._state.stop_requested = name
        return name

    def _declared(self, name: str):
        var = self._writes.get(name)
        if var is not None:
            return var, True
        var = self._reads.get(name)
        if var is None:
            raise UndeclaredAccess(f"tool {self.tool_id!r} did not declare {name!r} in its "
                                   "reads or writes")
        return var, False

    def __getitem__(self, name: str):
        var, writable = self._declared(name)
        self.touched.add(name)
        st = self._state
        if isinstance(var, Field):
            arr = st.ensure_field(var) if writable else st.fields[name]
            if writable:
                return arr
            view = arr.view()
            view.flags.writeable = False
            return view
        if isinstance(var, Scalar):
            return st.scalars[name]
        return st.resources[name]

    def __setitem__(self, name: str, value) -> None:
        var = self._writes.get(name)
        if var is None:
            raise UndeclaredAccess(f"tool {self.tool_id!r} did not declare {name!r} in its writes")
        self.touched.add(name)
        st = self._state
        if isinstance(var, Field):
            st.ensure_field(var)[...] = value
        elif isinstance(var, Scalar):
            st.scalars[name] = value
            st.declarations.setdefault(name, var)
        else:
            st.resources[name] = value

    def has(self, name: str) -> bool:
        """Whether a declared name has a value yet."""
        var, _ = self._declared(name)
        st = self._state
        store = st.fields if isinstance(var, Field) else \
            st.scalars if isinstance(var, Scalar) else st.resources
        return name in store

    def get(self, name: str, default=None):
        """The value of a declared name, or ``default`` while it has none."""
        return self[name] if self.has(name) else default

    # --- the engine interface for tools with special roles ---------------------------------
    def _allowed(self, flag: str, what: str) -> None:
        if not getattr(self.tool, flag, False):
            raise UndeclaredAccess(f"tool {self.tool_id!r} may not {what} (its class does not "
                                   f"set {flag} = True)")

    def create_particles(self, n: int, box: Box) -> None:
        self._allowed("creates_particles", "create particles")
        self._state.create_particles(n)
        self._state.box = box

    def reorder(self, order: np.ndarray) -> None:
        self._allowed("reorders_particles", "reorder particles")
        self._state.reorder(order)

    def redistribute(self, keep: np.ndarray, incoming: dict[str, np.ndarray] | None = None
                     ) -> None:
        """Keep rows ``keep`` and append ``incoming`` rows (domain decomposition)."""
        self._allowed("redistributes_particles", "move particles between processes")
        self._state.replace_rows(keep, incoming)

    def fields_of_rows(self, rows: np.ndarray) -> dict[str, np.ndarray]:
        """Every field's values at ``rows`` (the particles a migration sends away)."""
        self._allowed("redistributes_particles", "move particles between processes")
        return {name: arr[rows] for name, arr in self._state.fields.items()}

    def execute(self, child) -> None:
        body = getattr(self.tool, "body", None)
        if body is None or not any(child is c for c in body):
            raise UndeclaredAccess(f"tool {self.tool_id!r} may execute only tools of its body")
        self._executor.execute(child)

    def run_on_copy(self, keep: tuple[str, ...] = ()) -> None:
        self._allowed("scratch", "run its body on a copy of the state")
        self._executor.execute_on_copy(self.tool, keep)

    def snapshot(self) -> State:
        """The whole state (for writers, checkpoints, safety checks): do not modify it."""
        self._allowed("reads_all", "read the whole state")
        return self._state
