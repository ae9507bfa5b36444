"""How a tool combines values across processes: the serial communicator.

Every tool reaches the run's communicator as ``access.comm``. A tool that reduces particle
fields to scalars (energies, powers, residuals, safety checks) computes its local sums and
passes them through ``comm.sum`` (or ``sum_array``, ``max``, ``min``, ``first``); with one process
these return their arguments unchanged, so the serial run pays nothing. The MPI communicator
(:mod:`pipesph.parallel.comm`) has the same methods and returns the global values, equal on
every rank and independent of the rank count (sums are exact: ``math.fsum`` of the ranks'
partial sums). Tools that do this declare ``reduces_across_ranks = True``; a distributed run
refuses a tool that writes scalars from particle fields without it
(:mod:`pipesph.parallel.distribute`).
"""
from __future__ import annotations

from typing import Any

import numpy as np


class SerialComm:
    """One process: every reduction is the identity."""

    rank = 0
    size = 1
    distributed = False

    @property
    def is_root(self) -> bool:
        return self.rank == 0

    def sum(self, *values):
        """The global sums of scalars (one value: a float; several: a tuple of floats)."""
        return _unpack(tuple(float(v) for v in values))

    def sum_array(self, array: np.ndarray) -> np.ndarray:
        """The element-wise global sum of a small float64 array (a Gram matrix)."""
        return np.asarray(array, dtype=np.float64)

    def max(self, value: float) -> float:
        return value

    def min(self, value: float) -> float:
        return value

    def first(self, value: Any) -> Any:
        """The value of the lowest rank whose value is not None (a stop signal's name)."""
        return value

    def bcast(self, value: Any) -> Any:
        """The root's value on every rank."""
        return value

    def allgather(self, value: Any) -> list:
        return [value]

    def gather_fields(self, fields: dict[str, np.ndarray]) -> dict[str, np.ndarray] | None:
        """Every rank's rows concatenated in rank order, on the root (None elsewhere)."""
        return fields

    def abort(self, code: int) -> None:  # pragma: no cover - serial runs just exit
        raise SystemExit(code)


def _unpack(values: tuple):
    return values[0] if len(values) == 1 else values


#: the communicator of every run that is not distributed
SERIAL = SerialComm()
