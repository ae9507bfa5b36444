"""The simulation state: particle fields, scalars, shared resources, and the domain box."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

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
    def open(cls, ndim: int) -> "Box":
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
            if self.n == 0:
                raise RuntimeError(f"field {var.name!r} written before any particle exists")
            arr = np.zeros(var.shape(self.n, self.ndim), dtype=self.dtype_of(var))
            self.fields[var.name] = arr
        self.declarations.setdefault(var.name, var)
        return arr

    def create_particles(self, n: int) -> None:
        if self.n and self.n != n:
            raise RuntimeError("the particle set already exists")
        self.n = int(n)

    def reorder(self, order: np.ndarray) -> None:
        """Permute every particle field by ``order`` (new i <- old order[i])."""
        for name, arr in self.fields.items():
            self.fields[name] = np.ascontiguousarray(arr[order])


class Access:
    """What a tool sees of the state: only what it declared.

    ``access[name]`` returns a field (read-only view unless written), a scalar value, or a
    resource; ``access[name] = value`` sets a scalar or resource, or copies into a field.
    Anything undeclared raises :class:`UndeclaredAccess`.
    """

    __slots__ = ("state", "tool_id", "_reads", "_writes")

    def __init__(self, state: State, tool_id: str, reads: dict, writes: dict):
        self.state, self.tool_id, self._reads, self._writes = state, tool_id, reads, writes

    @property
    def n(self) -> int:
        return self.state.n

    @property
    def ndim(self) -> int:
        return self.state.ndim

    @property
    def real(self) -> np.dtype:
        return self.state.real

    @property
    def box(self) -> Box:
        return self.state.box

    def __getitem__(self, name: str):
        var = self._writes.get(name)
        writable = var is not None
        if var is None:
            var = self._reads.get(name)
            if var is None:
                raise UndeclaredAccess(f"tool {self.tool_id!r} did not declare {name!r} in its "
                                       "reads or writes")
        st = self.state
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
        st = self.state
        if isinstance(var, Field):
            st.ensure_field(var)[...] = value
        elif isinstance(var, Scalar):
            st.scalars[name] = value
            st.declarations.setdefault(name, var)
        else:
            st.resources[name] = value

    def get(self, name: str, default=None):
        try:
            return self[name]
        except KeyError:
            return default

    def has(self, name: str) -> bool:
        st = self.state
        return name in st.fields or name in st.scalars or name in st.resources
