"""Sparse cell-linked list for neighbour search, O(N) memory, no O(N^2) path.

Particles are binned into cubic-ish cells of edge >= ``support / s`` (``s`` =
subdivision).  Each cell gets an integer coordinate per axis and a linear
int64 key with x the fastest-varying axis.  Sorting the particles by key
(stable) makes the ``2s + 1`` cells of one x-row of the stencil contiguous in
memory, so the candidates of a cell are described by one index range
("segment") per stencil row: ``2s + 1`` rows in 2-D, ``(2s + 1)^2`` in 3-D,
plus one extra where a periodic x-row wraps around the box.

Open axes never allocate per-cell storage: coordinates are taken relative to
``box_lo`` (or to the median position when most particles lie beyond the clip
range from it) and clipped to +-2^23 cells in 2-D, about +-2^20 in 3-D.
Clipping is monotone, so true neighbours stay in the same or adjacent clipped
cells.  Occupied cells are the runs of the sorted keys; stencil rows are
located by (galloping) binary search among the occupied-cell keys.  Particles
may be anywhere, inf and NaN included: those land in a clipped cell and simply
have no finite-distance neighbours.

Periodic axes use ``ncell = floor(L / (support / s))`` cells of size
``L / ncell``, one fewer when ``L / ncell`` would exceed ``support / s`` by
less than the round-off guard (relative 1e-8) and more than ``2s + 1``
cells remain.  Open axes use cells of ``support / s * (1 + 1e-8)``.  The guard
makes the guarantee hold for float64 distances despite round-off in binning.

Usage::

    wrap_periodic(r, periodic, lo, hi)
    cl = build_cell_list(r, support, periodic, lo, hi)
    if not cl.is_identity:
        r = r[cl.order]; u = u[cl.order]; ...
    for i in range(N):
        c = cl.cell_of[i]
        for sg in range(cl.seg_ptr[c], cl.seg_ptr[c + 1]):
            for j in range(cl.seg_start[sg], cl.seg_end[sg]):
                rij = r[i] - (r[j] + cl.seg_shift[sg, :d])
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

__all__ = ["CellList", "build_cell_list", "neighbour_pairs", "wrap_periodic"]

#: Below this many particles the build runs single-threaded: numba's thread
#: start-up and barriers cost more than they save there, and much more on a
#: loaded machine.
PARALLEL_MIN_PARTICLES = 100_000

#: Relative safety margin on the cell edge: cells are at least
#: ``support / s * (1 + _GUARD)`` wide so that round-off in the binning can
#: never drop a pair whose float64 distance is below ``support``.
_GUARD = 1e-8
#: Open-axis cell coordinates (relative to box_lo) are clipped to +-2^23 cells in 2-D,
#: +-(2^20 - s - 1) in 3-D (int64 keys).  2^23 keeps the binning round-off
#: (~|q| * 4e-16 cells) well inside the guard.
_OPEN_CLIP_2D = 2**23


@dataclass(frozen=True, eq=False)
class CellList:
    """Result of :func:`build_cell_list` (all index arrays int64, new particle order).

    order:      (N,) stable permutation sorting particles by cell; ``field = field[order]``.
    cell_start: (n_occ+1,) particles of occupied cell c are ``cell_start[c]:cell_start[c+1]``.
    cell_of:    (N,) occupied-cell index of each particle in the new order (non-decreasing).
    seg_ptr:    (n_occ+1,) segments of cell c are ``seg_ptr[c]:seg_ptr[c+1]``.
    seg_start:  (n_seg,) first candidate particle of a segment.
    seg_end:    (n_seg,) one past the last candidate.
    seg_shift:  (n_seg, 3) float64 [m]; candidate j of segment sg is at ``r[j] + seg_shift[sg, :d]``.
    cell_size:  (d,) float64 [m] cell edge per axis.
    is_identity: True when ``order == arange(N)`` (input already sorted).
    """

    order: np.ndarray
    cell_start: np.ndarray
    cell_of: np.ndarray
    seg_ptr: np.ndarray
    seg_start: np.ndarray
    seg_end: np.ndarray
    seg_shift: np.ndarray
    cell_size: np.ndarray
    is_identity: bool

    @property
    def n_cells(self) -> int:
        """Number of occupied cells."""
        return int(self.cell_start.shape[0] - 1)

    @property
    def n_segments(self) -> int:
        """Total number of candidate segments."""
        return int(self.seg_start.shape[0])


# --------------------------------------------------------------------------
# periodic wrapping
# --------------------------------------------------------------------------
@numba.njit(cache=True, inline="always")
def _wrap_one(r, i, a, lo_a, hi_a, lo_store_a):
    x = r[i, a]
    if x >= lo_a and x < hi_a:
        return
    length = hi_a - lo_a
    y = x - lo_a
    y = lo_a + (y - length * np.floor(y / length))
    if y >= hi_a:  # x - lo was a tiny negative number
        y = lo_a
    r[i, a] = y
    v = r[i, a]  # re-read: float32 storage may round onto an edge
    if v >= hi_a or v < lo_a:
        r[i, a] = lo_store_a


@numba.njit(cache=True, parallel=True)
def _wrap_par(r, axes, lo, hi, lo_store):
    """lo_store[a]: smallest value of r's dtype that is >= lo[a] (as float64)."""
    for k in range(axes.shape[0]):
        a = axes[k]
        for i in numba.prange(r.shape[0]):
            _wrap_one(r, i, a, lo[a], hi[a], lo_store[a])


@numba.njit(cache=True)
def _wrap_ser(r, axes, lo, hi, lo_store):
    """Serial twin of :func:`_wrap_par`."""
    for k in range(axes.shape[0]):
        a = axes[k]
        for i in range(r.shape[0]):
            _wrap_one(r, i, a, lo[a], hi[a], lo_store[a])


def wrap_periodic(r, periodic, box_lo, box_hi) -> None:
    """In place: ``r[:, a]`` wrapped into ``[box_lo[a], box_hi[a])`` for each periodic axis a.

    r: (N, d) float32/float64 positions [m]; periodic: (d,) bool; box_lo/box_hi: (d,) [m].
    NaN stays NaN; +-inf becomes NaN.
    """
    if not isinstance(r, np.ndarray) or r.ndim != 2:
        raise ValueError("r must be an (N, d) numpy array")
    d = r.shape[1]
    per = np.broadcast_to(np.asarray(periodic, dtype=bool), (d,))
    lo = np.broadcast_to(np.asarray(box_lo, dtype=np.float64), (d,)).copy()
    hi = np.broadcast_to(np.asarray(box_hi, dtype=np.float64), (d,)).copy()
    axes = np.flatnonzero(per).astype(np.int64)
    if axes.size == 0 or r.shape[0] == 0:
        return
    for a in axes:
        if not (np.isfinite(lo[a]) and np.isfinite(hi[a]) and hi[a] > lo[a]):
            raise ValueError(f"periodic axis {a}: need finite box_lo < box_hi, got {lo[a]}, {hi[a]}")
    t = r.dtype.type
    lo_store = lo.copy()
    for a in axes:
        v = t(lo[a])
        if v < lo[a]:
            v = np.nextafter(v, t(np.inf))
        lo_store[a] = float(v)
    if r.shape[0] >= PARALLEL_MIN_PARTICLES and numba.get_num_threads() > 1:
        _wrap_par(r, axes, lo, hi, lo_store)
    else:
        _wrap_ser(r, axes, lo, hi, lo_store)


# --------------------------------------------------------------------------
# binning
# --------------------------------------------------------------------------
@numba.njit(cache=True, inline="always")
def _key_of(r, i, origin, inv_cell, cmin, cmax, offset, stride, is_open):
    """(linear key, clipped-on-an-open-axis flag) of particle i; NaN -> cmin, not flagged."""
    key = 0
    clipped = 0
    for a in range(r.shape[1]):
        q = np.floor((r[i, a] - origin[a]) * inv_cell[a])
        if not (q >= cmin[a]):
            c = cmin[a]
            if is_open[a] and q < cmin[a]:
                clipped = 1
        elif q > cmax[a]:
            c = cmax[a]
            if is_open[a]:
                clipped = 1
        else:
            c = np.int64(q)
        key += (c + offset[a]) * stride[a]
    return key, clipped


@numba.njit(cache=True, parallel=True)
def _cell_keys_par(r, origin, inv_cell, cmin, cmax, offset, stride, is_open):
    """(N,) int64 keys and the number of particles clipped on an open axis."""
    n = r.shape[0]
    keys = np.empty(n, dtype=np.int64)
    n_clip = 0
    for i in numba.prange(n):
        k, c = _key_of(r, i, origin, inv_cell, cmin, cmax, offset, stride, is_open)
        keys[i] = k
        n_clip += c
    return keys, n_clip


@numba.njit(cache=True)
def _cell_keys_ser(r, origin, inv_cell, cmin, cmax, offset, stride, is_open):
    """Serial twin of :func:`_cell_keys_par`."""
    n = r.shape[0]
    keys = np.empty(n, dtype=np.int64)
    n_clip = 0
    for i in range(n):
        k, c = _key_of(r, i, origin, inv_cell, cmin, cmax, offset, stride, is_open)
        keys[i] = k
        n_clip += c
    return keys, n_clip


@numba.njit(cache=True)
def _is_sorted(keys):
    for i in range(1, keys.shape[0]):
        if keys[i] < keys[i - 1]:
            return False
    return True


@numba.njit(cache=True)
def _runs(sorted_keys):
    """Occupied cells of sorted keys: (cell_start (n_occ+1,), cell_of (N,), unique keys (n_occ,))."""
    n = sorted_keys.shape[0]
    starts = np.empty(n + 1, dtype=np.int64)
    cell_of = np.empty(n, dtype=np.int64)
    c = -1
    for i in range(n):
        if i == 0 or sorted_keys[i] != sorted_keys[i - 1]:
            c += 1
            starts[c] = i
        cell_of[i] = c
    n_occ = c + 1
    starts[n_occ] = n
    cell_start = starts[: n_occ + 1].copy()
    ukeys = np.empty(n_occ, dtype=np.int64)
    for k in range(n_occ):
        ukeys[k] = sorted_keys[cell_start[k]]
    return cell_start, cell_of, ukeys


@numba.njit(cache=True, inline="always")
def _lower_bound(a, v, lo, hi):
    """First index in [lo, hi) with a[index] >= v (hi if none); a sorted ascending."""
    while lo < hi:
        mid = (lo + hi) >> 1
        if a[mid] < v:
            lo = mid + 1
        else:
            hi = mid
    return lo


@numba.njit(cache=True, inline="always")
def _lower_bound_hint(a, v, h):
    """First index with a[index] >= v, by galloping from the guess h: O(log |result - h|)."""
    n = a.shape[0]
    if h < 0:
        h = 0
    if h > n:
        h = n
    if h < n and a[h] < v:
        lo = h  # invariant: a[lo] < v
        step = 1
        hi = h + 1
        while hi < n and a[hi] < v:
            lo = hi
            step *= 2
            hi = lo + step
        if hi > n:
            hi = n
        return _lower_bound(a, v, lo + 1, hi)
    hi = h  # invariant: hi == n or a[hi] >= v
    step = 1
    lo = h - 1
    while lo >= 0 and a[lo] >= v:
        hi = lo
        step *= 2
        lo = hi - step
    if lo < -1:
        lo = -1
    return _lower_bound(a, v, lo + 1, hi)


@numba.njit(cache=True, inline="always")
def _cell_segments(c, ukeys, cell_start, span, stride, per, length, sub, first, write,
                   out_start, out_end, out_shift, hints):
    """Segments of occupied cell c, written (if ``write``) from position ``first``.

    Returns one past the last position.  A range that continues the previous
    segment of the cell with the same shift is merged into it, identically in
    the counting (write False) and the filling pass.  ``hints`` (int64, 4 per
    stencil row) holds the search results of the previous cell as guesses.
    """
    last_end = np.int64(-1)
    lsx = 0.0
    lsy = 0.0
    lsz = 0.0
    key = ukeys[c]
    cx = key % span[0]
    rem = key // span[0]
    cy = rem % span[1]
    cz = rem // span[1]
    sy = sub if span[1] > 1 or per[1] else 0
    sz = sub if span[2] > 1 or per[2] else 0
    pos = first
    nx = span[0]
    for oz in range(-sz, sz + 1):
        zz = cz + oz
        shz = 0.0
        if per[2]:
            if zz < 0:
                zz += span[2]
                shz = -length[2]
            elif zz >= span[2]:
                zz -= span[2]
                shz = length[2]
        elif zz < 0 or zz >= span[2]:
            continue
        for oy in range(-sy, sy + 1):
            yy = cy + oy
            shy = 0.0
            if per[1]:
                if yy < 0:
                    yy += span[1]
                    shy = -length[1]
                elif yy >= span[1]:
                    yy -= span[1]
                    shy = length[1]
            elif yy < 0 or yy >= span[1]:
                continue
            base = yy * stride[1] + zz * stride[2]
            xlo = cx - sub
            xhi = cx + sub
            # up to two x-ranges [x0, x1] with shifts (periodic wrap); open x is padded
            n_rng = 1
            x0a = xlo
            x1a = xhi
            sha = 0.0
            x0b = 0
            x1b = -1
            shb = 0.0
            if per[0]:
                if xlo < 0:
                    n_rng = 2
                    x0a = 0
                    x1a = xhi
                    x0b = xlo + nx
                    x1b = nx - 1
                    shb = -length[0]
                elif xhi >= nx:
                    n_rng = 2
                    x0a = xlo
                    x1a = nx - 1
                    x0b = 0
                    x1b = xhi - nx
                    shb = length[0]
            for k in range(n_rng):
                if k == 0:
                    x0 = x0a
                    x1 = x1a
                    shx = sha
                else:
                    x0 = x0b
                    x1 = x1b
                    shx = shb
                hk = 4 * ((oz + sz) * (2 * sy + 1) + (oy + sy)) + 2 * k
                a = _lower_bound_hint(ukeys, base + x0, hints[hk])
                b = _lower_bound_hint(ukeys, base + x1 + 1, max(a, hints[hk + 1]))
                hints[hk] = a
                hints[hk + 1] = b
                if a >= b:
                    continue
                start = cell_start[a]
                end = cell_start[b]
                if (pos > first and last_end == start
                        and lsx == shx and lsy == shy and lsz == shz):
                    last_end = end
                    if write:
                        out_end[pos - 1] = end
                    continue
                if write:
                    out_start[pos] = start
                    out_end[pos] = end
                    out_shift[pos, 0] = shx
                    out_shift[pos, 1] = shy
                    out_shift[pos, 2] = shz
                pos += 1
                last_end = end
                lsx = shx
                lsy = shy
                lsz = shz
    return pos


@numba.njit(cache=True)
def _count_chunk(c0, c1, ukeys, cell_start, span, stride, per, length, sub, counts):
    """counts[c] = number of segments of occupied cells c0 <= c < c1."""
    hints = np.full(4 * (2 * sub + 1) * (2 * sub + 1), c0, dtype=np.int64)
    dummy_i = np.empty(0, dtype=np.int64)
    dummy_f = np.empty((0, 3), dtype=np.float64)
    for c in range(c0, c1):
        counts[c] = _cell_segments(c, ukeys, cell_start, span, stride, per, length, sub, 0,
                                   False, dummy_i, dummy_i, dummy_f, hints)


@numba.njit(cache=True)
def _fill_chunk(c0, c1, ukeys, cell_start, span, stride, per, length, sub, seg_ptr,
                seg_start, seg_end, seg_shift):
    """Write the segments of occupied cells c0 <= c < c1 at seg_ptr[c]."""
    hints = np.full(4 * (2 * sub + 1) * (2 * sub + 1), c0, dtype=np.int64)
    for c in range(c0, c1):
        _cell_segments(c, ukeys, cell_start, span, stride, per, length, sub, seg_ptr[c],
                       True, seg_start, seg_end, seg_shift, hints)


@numba.njit(cache=True)
def _prefix(counts):
    n = counts.shape[0]
    ptr = np.empty(n + 1, dtype=np.int64)
    ptr[0] = 0
    for c in range(n):
        ptr[c + 1] = ptr[c] + counts[c]
    return ptr


@numba.njit(cache=True, parallel=True)
def _segments_par(ukeys, cell_start, span, stride, per, length, sub, n_chunk):
    """Count then fill, over n_chunk chunks of consecutive occupied cells in parallel;
    within a chunk the row searches of a cell start from those of the previous cell."""
    n_occ = ukeys.shape[0]
    n_chunk = max(1, min(n_occ, n_chunk))
    counts = np.empty(n_occ, dtype=np.int64)
    for ch in numba.prange(n_chunk):
        _count_chunk(ch * n_occ // n_chunk, (ch + 1) * n_occ // n_chunk, ukeys, cell_start,
                     span, stride, per, length, sub, counts)
    seg_ptr = _prefix(counts)
    n_seg = seg_ptr[n_occ]
    seg_start = np.empty(n_seg, dtype=np.int64)
    seg_end = np.empty(n_seg, dtype=np.int64)
    seg_shift = np.empty((n_seg, 3), dtype=np.float64)
    for ch in numba.prange(n_chunk):
        _fill_chunk(ch * n_occ // n_chunk, (ch + 1) * n_occ // n_chunk, ukeys, cell_start,
                    span, stride, per, length, sub, seg_ptr, seg_start, seg_end, seg_shift)
    return seg_ptr, seg_start, seg_end, seg_shift


@numba.njit(cache=True)
def _segments_ser(ukeys, cell_start, span, stride, per, length, sub):
    """Serial twin of :func:`_segments_par`."""
    n_occ = ukeys.shape[0]
    counts = np.empty(n_occ, dtype=np.int64)
    _count_chunk(0, n_occ, ukeys, cell_start, span, stride, per, length, sub, counts)
    seg_ptr = _prefix(counts)
    n_seg = seg_ptr[n_occ]
    seg_start = np.empty(n_seg, dtype=np.int64)
    seg_end = np.empty(n_seg, dtype=np.int64)
    seg_shift = np.empty((n_seg, 3), dtype=np.float64)
    _fill_chunk(0, n_occ, ukeys, cell_start, span, stride, per, length, sub, seg_ptr,
                seg_start, seg_end, seg_shift)
    return seg_ptr, seg_start, seg_end, seg_shift


def _layout(support, sub, per, lo, hi, r):
    """Per-axis binning parameters (all float64/int64 arrays of length d, spans padded to 3)."""
    d = per.shape[0]
    # linear keys must fit in int64: (2^31 - 1)^2 and (2^21 - 1)^3 do
    span_max = 2**31 - 1 if d == 2 else 2**21 - 1
    clip = min(_OPEN_CLIP_2D if d == 2 else 2**20, (span_max - 2 * sub - 1) // 2)
    width = support / sub
    origin = np.zeros(d)
    inv_cell = np.zeros(d)
    cell = np.zeros(d)
    cmin = np.zeros(d, dtype=np.int64)
    cmax = np.zeros(d, dtype=np.int64)
    offset = np.zeros(d, dtype=np.int64)
    span = np.ones(3, dtype=np.int64)
    length = np.zeros(3)
    for a in range(d):
        if per[a]:
            if not (np.isfinite(lo[a]) and np.isfinite(hi[a]) and hi[a] > lo[a]):
                raise ValueError(
                    f"periodic axis {a}: need finite box_lo < box_hi, got {lo[a]}, {hi[a]}"
                )
            L = float(hi[a] - lo[a])
            ratio = L / width
            ncell = int(math.floor(ratio)) if ratio < 2.0**62 else 2**62
            if ncell < 2 * sub + 1:
                raise ValueError(
                    f"periodic axis {a}: box length {L:g} holds only {ncell} cell(s) of size "
                    f">= support/subdivision = {width:g}; need at least 2*{sub}+1 = {2 * sub + 1} "
                    f"(box length >= {(2 * sub + 1) * width:g}) for support {support:g}"
                )
            # round-off guard: avoid cells that are only a hair wider than support/s
            if ncell > 2 * sub + 1 and L / ncell < width * (1.0 + _GUARD):
                ncell -= 1
            ncell = min(ncell, span_max)
            cell[a] = L / ncell
            origin[a] = lo[a]
            inv_cell[a] = ncell / L
            cmin[a] = 0
            cmax[a] = ncell - 1
            offset[a] = 0
            span[a] = ncell
            length[a] = L
        else:
            cell[a] = width * (1.0 + _GUARD)
            o = float(lo[a])
            if not np.isfinite(o):
                x = r[:, a]
                x = x[np.isfinite(x)]
                o = float(np.median(x)) if x.size else 0.0
            origin[a] = o
            inv_cell[a] = 1.0 / cell[a]
            cmin[a] = -clip
            cmax[a] = clip
            offset[a] = clip + sub
            span[a] = 2 * clip + 2 * sub + 1
    stride = np.ones(3, dtype=np.int64)
    stride[1] = span[0]
    stride[2] = span[0] * span[1]
    return origin, inv_cell, cell, cmin, cmax, offset, span, stride, length


def build_cell_list(r, support, periodic, box_lo, box_hi, subdivision=1) -> CellList:
    """Bin particles into a sparse cell-linked list.

    r: (N, d) positions [m], d = 2 or 3, float32 or float64, periodic axes already wrapped
       (see :func:`wrap_periodic`); any value, inf and NaN included, is accepted on open axes.
    support: kernel support radius [m]; pairs closer than this (float64 distance, minimum
       image on periodic axes) are guaranteed to be candidates, exactly once.
    periodic: (d,) bool.  box_lo, box_hi: (d,) [m]; define periodic axes, reference for open ones.
    subdivision: s >= 1; cells of edge >= support/s and a stencil of +-s cells.
    Raises ValueError for bad arguments or a periodic box shorter than (2s+1) support/s.
    """
    r = np.asarray(r)
    if r.ndim != 2 or r.shape[1] not in (2, 3):
        raise ValueError(f"r must have shape (N, 2) or (N, 3), got {r.shape}")
    if r.dtype not in (np.float32, np.float64):
        r = r.astype(np.float64)
    r = np.ascontiguousarray(r)
    n, d = r.shape
    support = float(support)
    if not (np.isfinite(support) and support > 0.0):
        raise ValueError(f"support must be a positive finite number, got {support}")
    sub = int(subdivision)
    if sub != subdivision or sub < 1 or sub > 64:
        raise ValueError(f"subdivision must be an integer in [1, 64], got {subdivision}")
    per = np.array(np.broadcast_to(np.asarray(periodic, dtype=bool), (d,)))
    lo = np.array(np.broadcast_to(np.asarray(box_lo, dtype=np.float64), (d,)))
    hi = np.array(np.broadcast_to(np.asarray(box_hi, dtype=np.float64), (d,)))

    origin, inv_cell, cell, cmin, cmax, offset, span, stride, length = _layout(
        support, sub, per, lo, hi, r
    )
    parallel = n >= PARALLEL_MIN_PARTICLES and numba.get_num_threads() > 1
    cell_keys = _cell_keys_par if parallel else _cell_keys_ser
    is_open = ~per
    stride_d = stride[:d].copy()
    keys, n_clip = cell_keys(r, origin, inv_cell, cmin, cmax, offset, stride_d, is_open)
    if 2 * n_clip > n:
        # box_lo is a poor reference for most particles: re-centre the open axes on the
        # median of the finite coordinates (one more O(N) pass, only in this case)
        for a in np.flatnonzero(is_open):
            x = r[:, a]
            x = x[np.isfinite(x)]
            if x.size:
                origin[a] = float(np.median(x))
        keys, n_clip = cell_keys(r, origin, inv_cell, cmin, cmax, offset, stride_d, is_open)
    if _is_sorted(keys):
        order = np.arange(n, dtype=np.int64)
        identity = True
        skeys = keys
    else:
        order = np.argsort(keys, kind="stable").astype(np.int64, copy=False)
        identity = False
        skeys = keys[order]
    cell_start, cell_of, ukeys = _runs(skeys)
    per3 = np.zeros(3, dtype=np.bool_)
    per3[:d] = per
    if parallel and ukeys.shape[0] >= 8 * numba.get_num_threads():
        seg_ptr, seg_start, seg_end, seg_shift = _segments_par(
            ukeys, cell_start, span, stride, per3, length, np.int64(sub),
            np.int64(8 * numba.get_num_threads()),
        )
    else:
        seg_ptr, seg_start, seg_end, seg_shift = _segments_ser(
            ukeys, cell_start, span, stride, per3, length, np.int64(sub)
        )
    return CellList(
        order=order,
        cell_start=cell_start,
        cell_of=cell_of,
        seg_ptr=seg_ptr,
        seg_start=seg_start,
        seg_end=seg_end,
        seg_shift=seg_shift,
        cell_size=cell,
        is_identity=identity,
    )


# --------------------------------------------------------------------------
# pair listing (tests / debugging)
# --------------------------------------------------------------------------
@numba.njit(cache=True)
def _pairs(r, cell_of, seg_ptr, seg_start, seg_end, seg_shift, support):
    n, d = r.shape
    s2 = support * support
    counts = np.zeros(n, dtype=np.int64)
    for i in range(n):
        c = cell_of[i]
        m = 0
        for sg in range(seg_ptr[c], seg_ptr[c + 1]):
            for j in range(seg_start[sg], seg_end[sg]):
                q2 = 0.0
                for a in range(d):
                    x = np.float64(r[i, a]) - (np.float64(r[j, a]) + seg_shift[sg, a])
                    q2 += x * x
                if q2 < s2:
                    m += 1
        counts[i] = m
    ptr = np.zeros(n + 1, dtype=np.int64)
    for i in range(n):
        ptr[i + 1] = ptr[i] + counts[i]
    total = ptr[n]
    pi = np.empty(total, dtype=np.int64)
    pj = np.empty(total, dtype=np.int64)
    ps = np.empty((total, d), dtype=np.float64)
    for i in range(n):
        c = cell_of[i]
        p = ptr[i]
        for sg in range(seg_ptr[c], seg_ptr[c + 1]):
            for j in range(seg_start[sg], seg_end[sg]):
                q2 = 0.0
                for a in range(d):
                    x = np.float64(r[i, a]) - (np.float64(r[j, a]) + seg_shift[sg, a])
                    q2 += x * x
                if q2 < s2:
                    pi[p] = i
                    pj[p] = j
                    for a in range(d):
                        ps[p, a] = seg_shift[sg, a]
                    p += 1
    return pi, pj, ps


def neighbour_pairs(r, cl: CellList, support):
    """All pairs (i, j, shift) with ``|r_i - (r_j + shift)|^2 < support^2`` (float64), i == j included.

    r: (N, d) positions in the NEW order (``r[cl.order]``).  Returns i (M,) int64,
    j (M,) int64 and shift (M, d) float64 [m], sorted by i.  For tests and debugging.
    """
    r = np.ascontiguousarray(r)
    if r.dtype not in (np.float32, np.float64):
        r = r.astype(np.float64)
    return _pairs(r, cl.cell_of, cl.seg_ptr, cl.seg_start, cl.seg_end, cl.seg_shift,
                  float(support))
