"""Recursive coordinate bisection (RCB) of the particles by count.

The domain splits in two along the longest axis of the particles it holds, at the position
that puts ``n_left_ranks / n_ranks`` of them on the left, and so on until every rank has one
box. The bisection of every node of a level runs together: each iteration of the search for
the split positions is one global sum of a count vector, so a level costs about 60 small
reductions whatever the rank count. Regions tile the whole domain: on a periodic axis they
lie inside the box; on an open axis the outer ones extend to +-inf.

Shapes: positions (n, d) float [m]; a :class:`Regions` holds ``lo, hi`` (P, d) and the tree
(``axis, split, left, right`` per internal node; leaves are ranks) used by :meth:`owner`.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: bisection iterations per level (the split's position to 2^-60 of the extent)
ITERATIONS = 60


@dataclass
class Regions:
    """Rank boxes of a decomposition (``lo[k], hi[k]``: rank k's box, (P, d) m) and the tree.

    ``axis[n], split[n]``: internal node n splits its box at ``x[axis] = split``; children
    ``left[n], right[n]`` are node indices (>= 0) or ranks as ``-1 - rank``.
    """

    lo: np.ndarray
    hi: np.ndarray
    axis: np.ndarray
    split: np.ndarray
    left: np.ndarray
    right: np.ndarray

    def owner(self, r: np.ndarray) -> np.ndarray:
        """(n,) int64 rank whose box holds each position (positions wrapped already)."""
        n = r.shape[0]
        if self.axis.size == 0:
            return np.zeros(n, dtype=np.int64)
        node = np.zeros(n, dtype=np.int64)  # >= 0: internal node; < 0: -1 - rank
        rows = np.arange(n)
        while True:
            open_ = node >= 0
            if not open_.any():
                break
            k = node[open_]
            go_left = r[rows[open_], self.axis[k]] < self.split[k]
            node[open_] = np.where(go_left, self.left[k], self.right[k])
        return -1 - node


def bisect(comm, r: np.ndarray, box, size: int | None = None) -> Regions:
    """RCB regions of ``size`` ranks (default ``comm.size``) for the particles ``r`` held
    across ``comm`` (each rank passes its own rows; with the serial communicator, one process
    decomposes the whole set). ``box``: the run's :class:`~pipesph.engine.state.Box`."""
    size = comm.size if size is None else size
    d = r.shape[1]
    r = np.asarray(r, dtype=np.float64)
    periodic = np.asarray(box.periodic, dtype=bool)
    root_lo = np.where(periodic, box.lo, -np.inf).astype(np.float64)
    root_hi = np.where(periodic, box.hi, np.inf).astype(np.float64)
    # a node: (first rank, rank count, lo, hi, tree index or None for a leaf)
    nodes = [(0, size, root_lo, root_hi)]
    member = np.zeros(r.shape[0], dtype=np.int64)  # node of each particle at this level
    lo_out = np.zeros((size, d))
    hi_out = np.zeros((size, d))
    axis_t: list[int] = []
    split_t: list[float] = []
    left_t: list[int] = []
    right_t: list[int] = []
    parent_slot: list[tuple[int, str] | None] = [None]  # where each node's index goes
    while True:
        internal = [k for k, nd in enumerate(nodes) if nd[1] > 1]
        for k, nd in enumerate(nodes):
            if nd[1] == 1:
                lo_out[nd[0]], hi_out[nd[0]] = nd[2], nd[3]
                _link(parent_slot[k], -1 - nd[0], left_t, right_t)
        if not internal:
            break
        count = len(nodes)
        ext_lo, ext_hi = _extents(comm, r, member, count)
        totals = np.rint(comm.sum_array(np.bincount(member, minlength=count).astype(float)))
        axes = np.zeros(count, dtype=np.int64)
        a = np.zeros(count)
        b = np.zeros(count)
        target = np.zeros(count)
        for k in internal:
            first, n_ranks, lo, hi = nodes[k]
            width = np.where(np.isfinite(ext_hi[k] - ext_lo[k]), ext_hi[k] - ext_lo[k], 0.0)
            axes[k] = int(np.argmax(width))
            a[k], b[k] = ext_lo[k, axes[k]], ext_hi[k, axes[k]]
            if not np.isfinite(a[k]):  # an empty node: split its box (or at 0)
                a[k] = b[k] = _middle(lo[axes[k]], hi[axes[k]])
            target[k] = np.floor(totals[k] * (n_ranks // 2) / n_ranks + 0.5)
        split = _search_splits(comm, r, member, axes, a, b, target, internal, count)
        new_nodes = []
        new_slots: list[tuple[int, str]] = []
        remap = np.zeros(count, dtype=np.int64)
        below_all = r[np.arange(r.shape[0]), axes[member]] < split[member] if r.shape[0] else \
            np.zeros(0, dtype=bool)
        new_member = np.zeros_like(member)
        for k, nd in enumerate(nodes):
            first, n_ranks, lo, hi = nd
            if n_ranks == 1:
                continue
            t = len(axis_t)
            axis_t.append(int(axes[k]))
            split_t.append(float(split[k]))
            left_t.append(0)
            right_t.append(0)
            _link(parent_slot[k], t, left_t, right_t)
            n_left = n_ranks // 2
            hi_left, lo_right = hi.copy(), lo.copy()
            hi_left[axes[k]] = lo_right[axes[k]] = split[k]
            remap[k] = len(new_nodes)
            new_nodes.append((first, n_left, lo.copy(), hi_left))
            new_slots.append((t, "left"))
            new_nodes.append((first + n_left, n_ranks - n_left, lo_right, hi.copy()))
            new_slots.append((t, "right"))
            mine = member == k
            new_member[mine] = remap[k] + np.where(below_all[mine], 0, 1)
        nodes, parent_slot, member = new_nodes, new_slots, new_member
    return Regions(lo=lo_out, hi=hi_out, axis=np.array(axis_t, dtype=np.int64),
                   split=np.array(split_t), left=np.array(left_t, dtype=np.int64),
                   right=np.array(right_t, dtype=np.int64))


def _link(slot, value, left, right) -> None:
    if slot is None:
        return
    index, side = slot
    (left if side == "left" else right)[index] = value


def _middle(lo: float, hi: float) -> float:
    if np.isfinite(lo) and np.isfinite(hi):
        return 0.5 * (lo + hi)
    return lo if np.isfinite(lo) else hi if np.isfinite(hi) else 0.0


def _extents(comm, r, member, count):
    """Per node, the global min and max position (count, d); +inf/-inf for empty nodes."""
    d = r.shape[1]
    lo = np.full((count, d), np.inf)
    hi = np.full((count, d), -np.inf)
    if r.shape[0]:
        np.minimum.at(lo, member, r)
        np.maximum.at(hi, member, r)
    parts = comm.allgather((lo, hi))
    return (np.min([p[0] for p in parts], axis=0), np.max([p[1] for p in parts], axis=0))


def _search_splits(comm, r, member, axes, a, b, target, internal, count):
    """Per internal node, the split s with about ``target`` particles below it (bisection on
    the position, one global count per iteration for every node at once)."""
    split = b.copy()
    rows = np.arange(r.shape[0])
    x = r[rows, axes[member]] if r.shape[0] else np.zeros(0)
    done = np.zeros(count, dtype=bool)
    mask = np.zeros(count, dtype=bool)
    mask[internal] = True
    lo, hi = a.copy(), b.copy()
    # the largest position must count as below a split at hi: open the upper end by one ulp
    hi = np.nextafter(hi, np.inf)
    for _ in range(ITERATIONS):
        mid = 0.5 * (lo + hi)
        below = np.bincount(member[x < mid[member]], minlength=count).astype(float)
        below = np.rint(comm.sum_array(below))
        for k in internal:
            if done[k]:
                continue
            if below[k] == target[k]:
                split[k], done[k] = mid[k], True
            elif below[k] < target[k]:
                lo[k] = mid[k]
            else:
                hi[k] = mid[k]
            split[k] = mid[k]
        if done[mask].all():
            break
    return split
