"""The halo: copies of the peers' particles within the kernel support of a rank's own.

Selection (:func:`select`, before every neighbour search): every rank publishes the bounding
box of its own particles (positions unwrapped around its region's centre on periodic axes,
so a particle that the search wrapped to the far side does not widen it), and sends a peer
every particle within the support of the peer's box, through all three periodic images of
each periodic axis. That is exact: a particle i of rank k lies in k's box, so any j with
|r_i - r_j| < support is within the support of the box. A rank's own periodic images need no
halo: the cell list wraps them itself.

Exchange (:meth:`HaloPlan.exchange`, by ``parallel.halo`` before each neighbour group): the
fields the group reads, packed in one float64 buffer per peer, one ``Alltoallv``. The halo
rows live in the plan, not in the state: tools other than the neighbour search and the
groups see only the rank's own particles, so every pointwise tool and every reduction runs
unchanged on them.

The neighbour search builds its cell list over the owned rows followed by the halo rows and
sorts that combined set (:meth:`HaloPlan.attach_order`); the groups evaluate their terms on
combined arrays (:meth:`HaloPlan.extended`) and keep the owned rows of the results
(:meth:`HaloPlan.restrict`). Shapes: owned fields (n, ...), halo fields (n_halo, ...),
combined (n + n_halo, ...) in the cell list's sorted order.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numba
import numpy as np


@dataclass
class HaloPlan:
    """Who sends what to whom for one neighbour search. ``send[k]``: rows (into the owned
    rows, in the current owned order) sent to rank k; ``recv_counts[k]``: rows received from
    rank k (the halo is their concatenation in rank order)."""

    comm: object
    send: list[np.ndarray]
    recv_counts: np.ndarray
    values: dict[str, np.ndarray] = field(default_factory=dict)
    order: np.ndarray | None = None  # combined sorted position -> concat index
    owned_pos: np.ndarray | None = None  # sorted positions of the owned rows, in owned order
    halo_pos: np.ndarray | None = None  # sorted positions of the halo rows, in halo order

    @property
    def n_halo(self) -> int:
        return int(self.recv_counts.sum())

    def exchange(self, fields: dict[str, np.ndarray]) -> None:
        """Send the listed owned fields' rows to the peers; keep the received halo rows."""
        names = list(fields)
        if not names:
            return
        if self.comm.size == 1:  # no peer: nothing to send or receive (no collective)
            for name in names:
                arr = np.asarray(fields[name])
                self.values[name] = np.empty((0,) + arr.shape[1:], dtype=arr.dtype)
            return
        flat = [np.asarray(fields[k]).reshape(len(fields[k]), -1) for k in names]
        widths = [f.shape[1] for f in flat]
        w = sum(widths)
        rows = np.concatenate(self.send) if self.send else np.zeros(0, dtype=np.int64)
        packed = np.empty((rows.size, w), dtype=np.float64)
        col = 0
        for f, wk in zip(flat, widths):
            packed[:, col:col + wk] = f[rows]
            col += wk
        send_counts = np.array([len(s) * w for s in self.send], dtype=np.int64)
        recv_counts = self.recv_counts.astype(np.int64) * w
        received = np.empty((self.n_halo, w), dtype=np.float64)
        _alltoallv(self.comm, packed, send_counts, received, recv_counts)
        col = 0
        for name, wk in zip(names, widths):
            shape = (self.n_halo,) + np.asarray(fields[name]).shape[1:]
            column = received[:, col:col + wk].astype(fields[name].dtype)
            self.values[name] = column.reshape(shape)
            col += wk

    def attach_order(self, order: np.ndarray, n_owned: int) -> np.ndarray:
        """Given the cell list's sort of (owned rows, halo rows), return the permutation of
        the owned rows that keeps them in the same relative order, and remember where each
        lands in the combined sorted set. The send lists follow the owned rows' new order."""
        owned_mask = order < n_owned
        perm = order[owned_mask]  # new owned row i <- old owned row perm[i]
        self.owned_pos = np.flatnonzero(owned_mask)
        halo_at = np.flatnonzero(~owned_mask)
        self.halo_pos = np.empty(halo_at.size, dtype=np.int64)
        self.halo_pos[order[halo_at] - n_owned] = halo_at  # halo row k sits at halo_pos[k]
        combined = order.copy()
        combined[owned_mask] = np.arange(n_owned)
        self.order = combined
        inverse = np.empty(n_owned, dtype=np.int64)
        inverse[perm] = np.arange(n_owned)
        self.send = [inverse[s] for s in self.send]
        return perm

    def extended(self, name: str, owned: np.ndarray) -> np.ndarray:
        """The field on the combined sorted set (owned rows then halo rows, sorted)."""
        halo = self.values.get(name)
        if halo is None:
            raise RuntimeError(f"the halo does not hold {name!r}: no parallel.halo tool "
                               "exchanged it before this neighbour group")
        out = np.empty((len(self.order),) + owned.shape[1:], dtype=owned.dtype)
        out[self.owned_pos] = owned
        out[self.halo_pos] = halo
        out.flags.writeable = False  # as the serial loop gets it: one compiled signature
        return out

    def restrict(self, combined: np.ndarray) -> np.ndarray:
        """The owned rows (in owned order) of a result on the combined sorted set."""
        return combined[self.owned_pos]


def _alltoallv(comm, send, send_counts, recv, recv_counts) -> None:
    mpi = comm.comm
    send_displ = np.concatenate([[0], np.cumsum(send_counts)[:-1]])
    recv_displ = np.concatenate([[0], np.cumsum(recv_counts)[:-1]])
    from mpi4py import MPI

    mpi.Alltoallv([send, (send_counts, send_displ), MPI.DOUBLE],
                  [recv, (recv_counts, recv_displ), MPI.DOUBLE])


@numba.njit(cache=True)
def _bounds(r, centre, length, periodic, lo, hi):
    """lo, hi (d,) of r (n, d), unwrapped around centre on the periodic axes (one pass)."""
    n, d = r.shape
    for a in range(d):
        lo[a] = np.inf
        hi[a] = -np.inf
    for i in range(n):
        for a in range(d):
            x = r[i, a]
            if periodic[a]:
                x -= length[a] * np.floor((x - centre[a]) / length[a] + 0.5)
            if x < lo[a]:
                lo[a] = x
            if x > hi[a]:
                hi[a] = x


@numba.njit(cache=True)
def _near_box(r, centre, length, periodic, lo, hi, reach):
    """Rows of r (n, d) within ``reach`` of the box [lo, hi] (unwrapped around centre on the
    periodic axes, through the images -L, 0, +L), as an index array."""
    n, d = r.shape
    out = np.empty(n, dtype=np.int64)
    count = 0
    reach2 = reach * reach
    for i in range(n):
        dist2 = 0.0
        for a in range(d):
            x = r[i, a]
            if periodic[a]:
                x -= length[a] * np.floor((x - centre[a]) / length[a] + 0.5)
                g = np.inf
                for k in range(-1, 2):
                    y = x + k * length[a]
                    gk = max(lo[a] - y, y - hi[a], 0.0)
                    if gk < g:
                        g = gk
            else:
                g = max(lo[a] - x, x - hi[a], 0.0)
            dist2 += g * g
        if dist2 <= reach2:
            out[count] = i
            count += 1
    return out[:count]


def _box_arrays(box, d):
    per = np.asarray(box.periodic, dtype=np.bool_)
    length = np.where(per, np.asarray(box.length, dtype=np.float64), 1.0)
    return per, length


def local_box(r: np.ndarray, box, centre: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Bounding box (lo, hi) of positions r (n, d), unwrapped around ``centre`` on the
    periodic axes; an empty set gives an empty box (lo = +inf, hi = -inf)."""
    d = r.shape[1]
    per, length = _box_arrays(box, d)
    lo, hi = np.empty(d), np.empty(d)
    _bounds(np.asarray(r, dtype=np.float64), np.asarray(centre, dtype=np.float64), length, per,
            lo, hi)
    return lo, hi


def select(comm, r: np.ndarray, box, support: float, centre: np.ndarray) -> HaloPlan:
    """The halo plan of the current positions r (n, d) of this rank's particles: every
    particle within ``support`` of a peer's bounding box goes to that peer."""
    if comm.size == 1:  # no peer
        return HaloPlan(comm=comm, send=[np.zeros(0, dtype=np.int64)],
                        recv_counts=np.zeros(1, dtype=np.int64))
    lo, hi = local_box(r, box, centre)
    boxes = comm.allgather((lo, hi, np.asarray(centre, dtype=np.float64)))
    per, length = _box_arrays(box, r.shape[1])
    r64 = np.asarray(r, dtype=np.float64)
    reach = support * (1.0 + 1e-9)
    send = []
    for k, (lo_k, hi_k, c_k) in enumerate(boxes):
        if k == comm.rank or not np.all(lo_k <= hi_k) or not r.shape[0]:
            send.append(np.zeros(0, dtype=np.int64))
            continue
        send.append(_near_box(r64, c_k, length, per, lo_k, hi_k, reach))
    counts = np.array([len(s) for s in send], dtype=np.int64)
    recv = np.array(comm.comm.alltoall(list(counts)), dtype=np.int64)
    return HaloPlan(comm=comm, send=send, recv_counts=recv)


class HaloNeighbours:
    """The neighbour search's result in a distributed run: the cell list of the combined
    (owned + halo) set, sorted, and the plan (``halo``) that maps it to the owned rows."""

    def __init__(self, cells, halo: HaloPlan):
        self.cells, self.halo = cells, halo

    def __getattr__(self, name):
        return getattr(self.cells, name)
