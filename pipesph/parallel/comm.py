"""The MPI communicator behind ``access.comm`` (same methods as
:class:`pipesph.engine.comm.SerialComm`).

Reductions are reproducible and independent of the rank count: the ranks' partial sums are
gathered to every rank and added by ``math.fsum`` (exactly rounded), never by MPI's own
reduction tree. The messages are small (a few floats per reduction).
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np


class MpiComm:
    """A wrapper of an ``mpi4py`` communicator (``MPI.COMM_WORLD`` by default)."""

    distributed = True

    def __init__(self, comm):
        self.comm = comm
        self.rank = comm.Get_rank()
        self.size = comm.Get_size()

    @property
    def is_root(self) -> bool:
        return self.rank == 0

    def sum(self, *values):
        local = np.array([float(v) for v in values], dtype=np.float64)
        parts = np.empty((self.size, local.size), dtype=np.float64)
        self.comm.Allgather(local, parts)
        total = tuple(math.fsum(parts[:, k]) for k in range(local.size))
        return total[0] if len(total) == 1 else total

    def sum_array(self, array: np.ndarray) -> np.ndarray:
        local = np.ascontiguousarray(array, dtype=np.float64)
        parts = np.empty((self.size,) + local.shape, dtype=np.float64)
        self.comm.Allgather(local, parts)
        flat = parts.reshape(self.size, -1)
        out = np.array([math.fsum(flat[:, k]) for k in range(flat.shape[1])])
        return out.reshape(local.shape)

    def max(self, value: float) -> float:
        return max(self.comm.allgather(value))

    def min(self, value: float) -> float:
        return min(self.comm.allgather(value))

    def first(self, value: Any) -> Any:
        return next((v for v in self.comm.allgather(value) if v is not None), None)

    def bcast(self, value: Any) -> Any:
        return self.comm.bcast(value, root=0)

    def allgather(self, value: Any) -> list:
        return self.comm.allgather(value)

    def gather_fields(self, fields: dict[str, np.ndarray]) -> dict[str, np.ndarray] | None:
        """Every rank's rows of each field concatenated in rank order, on the root."""
        if self.size == 1:
            return fields
        names = sorted(fields)
        parts = self.comm.gather({k: fields[k] for k in names}, root=0)
        if not self.is_root:
            return None
        return {k: np.concatenate([p[k] for p in parts]) for k in names}

    def abort(self, code: int) -> None:
        self.comm.Abort(code)
