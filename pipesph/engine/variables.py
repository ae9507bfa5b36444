"""Declarations of what tools read and write: particle fields and scalars, with units."""
from __future__ import annotations

from dataclasses import dataclass

#: Dimension names of particle fields. ``particle`` is the particle axis (length N);
#: ``dim`` is the space axis (length 2 or 3).
PARTICLE = "particle"
DIM = "dim"


@dataclass(frozen=True)
class Field:
    """A per-particle array in the state.

    ``dims`` is ``("particle",)`` for a scalar field, shape (N,), or ``("particle", "dim")``
    for a vector field, shape (N, ndim). ``dtype`` is ``"real"`` (the run's floating-point
    type, float64 or float32) or a numpy dtype name such as ``"int64"``.
    """

    name: str
    units: str = "1"
    doc: str = ""
    dims: tuple[str, ...] = (PARTICLE,)
    dtype: str = "real"
    #: columns of a (N, width) work field (dims ``("particle", "<name>")``); 0 otherwise
    width: int = 0
    #: value the field has before any tool writes it (accumulated quantities: 0); None: none
    initial: float | None = None

    @property
    def is_vector(self) -> bool:
        return self.dims == (PARTICLE, DIM)

    def shape(self, n: int, ndim: int) -> tuple[int, ...]:
        if self.width:
            return (n, self.width)
        return (n, ndim) if self.is_vector else (n,)


@dataclass(frozen=True)
class Scalar:
    """A named number in the state: time, dt, step, reductions, flags."""

    name: str
    units: str = "1"
    doc: str = ""
    dtype: str = "real"


def vector(name: str, units: str = "1", doc: str = "") -> Field:
    """Shorthand for a (N, ndim) field."""
    return Field(name, units=units, doc=doc, dims=(PARTICLE, DIM))



@dataclass(frozen=True)
class Resource:
    """A non-numeric object shared between tools (a neighbour list, a kernel)."""

    name: str
    doc: str = ""
    units: str = ""


Variable = Field | Scalar | Resource
