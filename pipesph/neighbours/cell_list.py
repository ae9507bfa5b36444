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

Sorting: when the keys are already non-decreasing (particles reordered by the
previous build and not moved across cells) nothing is permuted
(``is_identity``); a few out-of-place particles go through numpy's stable
timsort; otherwise a stable LSD radix sort (numba) is used.  Below
``PARALLEL_MIN_PARTICLES`` everything runs single-threaded.  Each loop with a parallel
form (wrapping, keys, segments) is one Python body compiled twice
(:func:`~pipesph.neighbours.jit_copies.parallel_and_serial`): ``_wrap.parallel`` and
``_wrap.serial`` give bit-identical results.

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

from .jit_copies import parallel_and_serial

__all__ = ["CellList", "build_cell_list", "neighbour_pairs", "wrap_periodic"]

#: Below this many particles the build (and wrap_periodic) runs single-threaded:
#: at N = 40,000 a serial build takes well under 1 ms, and numba's thread barriers
#: can cost many milliseconds on a busy machine.
PARALLEL_MIN_PARTICLES = 200_000

#: Relative safety margin on the cell edge: cells are at least
#: ``support / s * (1 + _GUARD)`` wide so that round-off in the binning can
#: never drop a pair whose float64 distance is below ``support``.
_GUARD = 1e-8
#: Open-axis cell coordinates (relative to box_lo) are clipped to +-2^23 cells in 2-D,
#: +-(2^20 - s - 1) in 3-D (int64 keys).  2^23 keeps the binning round-off
#: (~|q| * 4e-16 cells) well inside the guard.
_OPEN_CLIP_2D = 2**23


def _parallel(n: int) -> bool:
    """Whether a build (or wrap) of n particles takes the parallel variants."""
    return n >= PARALLEL_MIN_PARTICLES and numba.get_num_threads() > 1


@dataclass(frozen=True, eq=False)
class CellList:
    """Result of :func:`build_cell_list` (all index arrays int64, new particle order).

    order:      (N,) stable permutation sorting particles by cell; ``field = field[order]``.
    cell_start: (n_occ+1,) particles of occupied cell c are ``cell_start[c]:cell_start[c+1]``.
    cell_of:    (N,) occupied-cell index of each particle in the new order (non-decreasing).
    seg_ptr:    (n_occ+1,) segments of cell c are ``seg_ptr[c]:seg_ptr[c+1]``.
    seg_start:  (n_seg,) first candidate particle of a segment.
    seg_end:    (n_seg,) one past the last candidate.
    seg_shift:  (n_seg, 3) float64 [m]; candidate j of segment sg sits at
                ``r[j] + seg_shift[sg, :d]``.
    cell_size:  (d,) float64 [m] cell edge per axis.
    is_identity: True when ``order == arange(N)`` (input already sorted).

    Instances compare by identity (``eq=False``: the fields are numpy arrays).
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
# Hot loops keep array arguments out of inlined helpers (numba would add
# reference counting per call); helpers below take and return scalars only.
@numba.njit(cache=True, inline="always")
def _wrapped(x, lo_a, hi_a):
    """x mapped into [lo_a, hi_a) by whole periods (float64); NaN/inf give NaN."""
    length = hi_a - lo_a
    y = x - lo_a
    y = lo_a + (y - length * np.floor(y / length))
    if y >= hi_a:  # x - lo was a tiny negative number
        y = lo_a
    return y


@parallel_and_serial
def _wrap(r, axes, lo, hi, lo_store):
    """lo_store[a]: smallest value of r's dtype that is >= lo[a] (as float64)."""
    for k in range(axes.shape[0]):
        a = axes[k]
        lo_a = lo[a]
        hi_a = hi[a]
        lo_s = lo_store[a]
        for i in numba.prange(r.shape[0]):
            x = r[i, a]
            if not (x >= lo_a and x < hi_a):
                r[i, a] = _wrapped(x, lo_a, hi_a)
                v = r[i, a]  # re-read: float32 storage may round onto an edge
                if v >= hi_a or v < lo_a:
                    r[i, a] = lo_s


def wrap_periodic(r, periodic, box_lo, box_hi) -> None:
    """In place: ``r[:, a]`` wrapped into ``[box_lo[a], box_hi[a])`` for each periodic axis a.

    r: (N, d) float32/float64 positions [m]; periodic: (d,) bool; box_lo/box_hi: (d,) [m].
    NaN stays NaN; +-inf becomes NaN.
    """
    if not isinstance(r, np.ndarray) or r.ndim != 2 or r.dtype not in (np.float32, np.float64):
        raise ValueError("r must be an (N, d) float32/float64 numpy array (modified in place)")
    d = r.shape[1]
    per = np.broadcast_to(np.asarray(periodic, dtype=bool), (d,))
    lo = np.broadcast_to(np.asarray(box_lo, dtype=np.float64), (d,)).copy()
    hi = np.broadcast_to(np.asarray(box_hi, dtype=np.float64), (d,)).copy()
    axes = np.flatnonzero(per).astype(np.int64)
    if axes.size == 0 or r.shape[0] == 0:
        return
    for a in axes:
        if not (np.isfinite(lo[a]) and np.isfinite(hi[a]) and hi[a] > lo[a]):
            raise ValueError(
                f"periodic axis {a}: need finite box_lo < box_hi, got {lo[a]}, {hi[a]}"
            )
    t = r.dtype.type
    lo_store = lo.copy()
    for a in axes:
        v = t(lo[a])
        if v < lo[a]:
            v = np.nextafter(v, t(np.inf))
        lo_store[a] = float(v)
    _wrap.pick(_parallel(r.shape[0]))(r, axes, lo, hi, lo_store)


# --------------------------------------------------------------------------
# binning
# --------------------------------------------------------------------------
@numba.njit(cache=True, inline="always")
def _coord(x, o, inv, lo, hi, is_open):
    """(cell coordinate clamped to [lo, hi], 1 if clipped on an open axis); NaN -> (lo, 0)."""
    q = np.floor((x - o) * inv)
    if q >= lo:
        if q <= hi:
            return np.int64(q), 0
        return np.int64(hi), 1 if is_open else 0
    if q < lo:
        return np.int64(lo), 1 if is_open else 0
    return np.int64(lo), 0


@parallel_and_serial
def _cell_keys(r, origin, inv_cell, cmin, cmax, offset, stride, is_open):
    """(N,) int64 cell keys (x fastest) and the number of particles clipped on an open axis."""
    n, d = r.shape
    keys = np.empty(n, dtype=np.int64)
    n_clip = 0
    o0, i0, l0, h0 = origin[0], inv_cell[0], np.float64(cmin[0]), np.float64(cmax[0])
    o1, i1, l1, h1 = origin[1], inv_cell[1], np.float64(cmin[1]), np.float64(cmax[1])
    f0, s0, p0 = offset[0], stride[0], is_open[0]
    f1, s1, p1 = offset[1], stride[1], is_open[1]
    if d == 2:
        for i in numba.prange(n):
            c0, k0 = _coord(r[i, 0], o0, i0, l0, h0, p0)
            c1, k1 = _coord(r[i, 1], o1, i1, l1, h1, p1)
            keys[i] = (c0 + f0) * s0 + (c1 + f1) * s1
            n_clip += k0 | k1
    else:
        o2, i2, l2, h2 = origin[2], inv_cell[2], np.float64(cmin[2]), np.float64(cmax[2])
        f2, s2, p2 = offset[2], stride[2], is_open[2]
        for i in numba.prange(n):
            c0, k0 = _coord(r[i, 0], o0, i0, l0, h0, p0)
            c1, k1 = _coord(r[i, 1], o1, i1, l1, h1, p1)
            c2, k2 = _coord(r[i, 2], o2, i2, l2, h2, p2)
            keys[i] = (c0 + f0) * s0 + (c1 + f1) * s1 + (c2 + f2) * s2
            n_clip += k0 | k1 | k2
    return keys, n_clip


@numba.njit(cache=True)
def _descents(keys):
    """Number of i with keys[i] < keys[i - 1] (0: already sorted)."""
    m = 0
    for i in range(1, keys.shape[0]):
        if keys[i] < keys[i - 1]:
            m += 1
    return m


@numba.njit(cache=True)
def _radix_argsort(keys):
    """Stable LSD radix argsort of int64 keys >= 0: (order (N,), keys[order] (N,)).

    O(N) per pass with <= 11-bit digits over the bits of max - min (at most 6 passes)."""
    n = keys.shape[0]
    kmin = keys[0]
    kmax = keys[0]
    for i in range(n):
        v = keys[i]
        kmin = min(kmin, v)
        kmax = max(kmax, v)
    span = kmax - kmin
    bits = 0
    while bits < 63 and (span >> bits) > 0:
        bits += 1
    n_pass = max(1, (bits + 10) // 11)
    width = max(1, (bits + n_pass - 1) // n_pass)
    mask = (1 << width) - 1
    ka = np.empty(n, dtype=np.int64)
    kb = np.empty(n, dtype=np.int64)
    ia = np.empty(n, dtype=np.int64)
    ib = np.empty(n, dtype=np.int64)
    for i in range(n):
        ka[i] = keys[i] - kmin
        ia[i] = i
    hist = np.empty(1 << width, dtype=np.int64)
    for p in range(n_pass):
        sh = p * width
        hist[:] = 0
        for i in range(n):
            hist[(ka[i] >> sh) & mask] += 1
        tot = 0
        for b in range(hist.shape[0]):
            cnt = hist[b]
            hist[b] = tot
            tot += cnt
        for i in range(n):
            b = (ka[i] >> sh) & mask
            j = hist[b]
            hist[b] = j + 1
            kb[j] = ka[i]
            ib[j] = ia[i]
        ka, kb = kb, ka
        ia, ib = ib, ia
    for i in range(n):
        ka[i] += kmin
    return ia, ka


@numba.njit(cache=True)
def _runs(sorted_keys):
    """Occupied cells of sorted keys: (cell_start (n_occ+1,), cell_of (N,), ukeys (n_occ,))."""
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


@numba.njit(cache=True)
def _lower_bound(a, v, lo, hi):
    """First index in [lo, hi) with a[index] >= v (hi if none); a sorted ascending."""
    while lo < hi:
        mid = (lo + hi) >> 1
        if a[mid] < v:
            lo = mid + 1
        else:
            hi = mid
    return lo


@numba.njit(cache=True)
def _lower_bound_hint(a, v, h):
    """First index with a[index] >= v, by galloping from the guess h: O(log |result - h|)."""
    n = a.shape[0]
    h = max(h, 0)
    h = min(h, n)
    if h < n and a[h] < v:
        lo = h  # invariant: a[lo] < v
        step = 1
        hi = h + 1
        while hi < n and a[hi] < v:
            lo = hi
            step *= 2
            hi = lo + step
        hi = min(hi, n)
        return _lower_bound(a, v, lo + 1, hi)
    hi = h  # invariant: hi == n or a[hi] >= v
    step = 1
    lo = h - 1
    while lo >= 0 and a[lo] >= v:
        hi = lo
        step *= 2
        lo = hi - step
    lo = max(lo, -1)
    return _lower_bound(a, v, lo + 1, hi)


@numba.njit(cache=True)
def _chunk_segments(c0, c1, ukeys, cell_start, span, stride, per, length, sub, write,
                    counts, seg_ptr, out_start, out_end, out_shift):
    """Segments of occupied cells c0 <= c < c1.

    Counting pass (write False): counts[c] = number of segments of cell c.
    Filling pass (write True): segments of c written from seg_ptr[c].
    Per stencil row (and wrapped part of a periodic x-row) one key range
    [base + x0, base + x1] is looked up among the occupied-cell keys; a range
    continuing the previous segment of the cell with the same shift is merged
    into it (identically in both passes).  The searches of a cell start from the
    results of the previous cell (``hints``), so a sweep costs O(1) per row.
    """
    hints = np.full(4 * (2 * sub + 1) * (2 * sub + 1), c0, dtype=np.int64)
    nx = span[0]
    ny = span[1]
    nz = span[2]
    sy = sub if ny > 1 or per[1] else 0
    sz = sub if nz > 1 or per[2] else 0
    px = per[0]
    py = per[1]
    pz = per[2]
    lx = length[0]
    ly = length[1]
    lz = length[2]
    st1 = stride[1]
    st2 = stride[2]
    for c in range(c0, c1):
        key = ukeys[c]
        cx = key % nx
        rem = key // nx
        cy = rem % ny
        cz = rem // ny
        first = seg_ptr[c] if write else 0
        pos = first
        last_end = -1
        lsx = 0.0
        lsy = 0.0
        lsz = 0.0
        for oz in range(-sz, sz + 1):
            zz, shz, inside = _wrap_row(cz + oz, nz, pz, lz)
            if not inside:
                continue
            for oy in range(-sy, sy + 1):
                yy, shy, inside = _wrap_row(cy + oy, ny, py, ly)
                if not inside:
                    continue
                base = yy * st1 + zz * st2
                hk = 4 * ((oz + sz) * (2 * sy + 1) + (oy + sy))
                # x-ranges: one (open x is padded, so cx +- sub is always valid), or two
                # where a periodic row wraps: unshifted part first, then the image part
                n_rng = 1
                x0a = cx - sub
                x1a = cx + sub
                x0b = 0
                x1b = -1
                shb = 0.0
                if px:
                    if cx - sub < 0:
                        n_rng = 2
                        x0a = 0
                        x0b = cx - sub + nx
                        x1b = nx - 1
                        shb = -lx
                    elif cx + sub >= nx:
                        n_rng = 2
                        x1a = nx - 1
                        x0b = 0
                        x1b = cx + sub - nx
                        shb = lx
                for k in range(n_rng):
                    if k == 0:
                        x0 = x0a
                        x1 = x1a
                        shx = 0.0
                    else:
                        x0 = x0b
                        x1 = x1b
                        shx = shb
                    h = hk + 2 * k
                    ia = _lower_bound_hint(ukeys, base + x0, hints[h])
                    ib = _lower_bound_hint(ukeys, base + x1 + 1, max(ia, hints[h + 1]))
                    hints[h] = ia
                    hints[h + 1] = ib
                    if ia >= ib:
                        continue
                    start = cell_start[ia]
                    end = cell_start[ib]
                    if (pos > first and last_end == start
                            and lsx == shx and lsy == shy and lsz == shz):
                        if write:
                            out_end[pos - 1] = end
                    else:
                        if write:
                            out_start[pos] = start
                            out_end[pos] = end
                            out_shift[pos, 0] = shx
                            out_shift[pos, 1] = shy
                            out_shift[pos, 2] = shz
                        pos += 1
                        lsx = shx
                        lsy = shy
                        lsz = shz
                    last_end = end
        if not write:
            counts[c] = pos


@numba.njit(cache=True)
def _wrap_row(c, n, periodic, length):
    """Cell row index c of an axis with n cells -> (index, image shift, exists)."""
    if periodic:
        if c < 0:
            return c + n, -length, True
        if c >= n:
            return c - n, length, True
        return c, 0.0, True
    return c, 0.0, 0 <= c < n


@numba.njit(cache=True)
def _prefix(counts):
    n = counts.shape[0]
    ptr = np.empty(n + 1, dtype=np.int64)
    ptr[0] = 0
    for c in range(n):
        ptr[c + 1] = ptr[c] + counts[c]
    return ptr


@parallel_and_serial
def _segments(ukeys, cell_start, span, stride, per, length, sub, n_chunk):
    """(seg_ptr, seg_start, seg_end, seg_shift): count, then fill, over n_chunk chunks of
    consecutive occupied cells (in parallel in the parallel variant; the serial one is
    called with n_chunk = 1)."""
    n_occ = ukeys.shape[0]
    n_chunk = max(1, min(n_occ, n_chunk))
    counts = np.empty(n_occ, dtype=np.int64)
    dummy_i = np.empty(0, dtype=np.int64)
    dummy_f = np.empty((0, 3), dtype=np.float64)
    for ch in numba.prange(n_chunk):
        _chunk_segments(ch * n_occ // n_chunk, (ch + 1) * n_occ // n_chunk, ukeys, cell_start,
                        span, stride, per, length, sub, False, counts, dummy_i, dummy_i,
                        dummy_i, dummy_f)
    seg_ptr = _prefix(counts)
    n_seg = seg_ptr[n_occ]
    seg_start = np.empty(n_seg, dtype=np.int64)
    seg_end = np.empty(n_seg, dtype=np.int64)
    seg_shift = np.empty((n_seg, 3), dtype=np.float64)
    for ch in numba.prange(n_chunk):
        _chunk_segments(ch * n_occ // n_chunk, (ch + 1) * n_occ // n_chunk, ukeys, cell_start,
                        span, stride, per, length, sub, True, counts, seg_ptr, seg_start,
                        seg_end, seg_shift)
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
            ncell = math.floor(ratio) if ratio < 2.0**62 else 2**62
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
    parallel = _parallel(n)
    cell_keys = _cell_keys.pick(parallel)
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
    n_desc = _descents(keys)
    identity = n_desc == 0
    if identity:
        order = np.arange(n, dtype=np.int64)
        skeys = keys
    elif n_desc * 64 < n:
        # a few displaced particles (the usual case between steps): timsort gallops
        order = np.argsort(keys, kind="stable").astype(np.int64, copy=False)
        skeys = keys[order]
    else:
        order, skeys = _radix_argsort(keys)
    cell_start, cell_of, ukeys = _runs(skeys)
    per3 = np.zeros(3, dtype=np.bool_)
    per3[:d] = per
    n_chunk = 8 * numba.get_num_threads()
    parallel = parallel and ukeys.shape[0] >= n_chunk
    seg_ptr, seg_start, seg_end, seg_shift = _segments.pick(parallel)(
        ukeys, cell_start, span, stride, per3, length, np.int64(sub),
        np.int64(n_chunk if parallel else 1),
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
    """Pass 0 counts each particle's pairs (``ptr``), pass 1 writes them."""
    n, d = r.shape
    s2 = support * support
    ptr = np.zeros(n + 1, dtype=np.int64)
    pi = np.empty(0, dtype=np.int64)
    pj = np.empty(0, dtype=np.int64)
    ps = np.empty((0, d), dtype=np.float64)
    for fill in range(2):
        if fill:
            pi = np.empty(ptr[n], dtype=np.int64)
            pj = np.empty(ptr[n], dtype=np.int64)
            ps = np.empty((ptr[n], d), dtype=np.float64)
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
                        if fill:
                            pi[p] = i
                            pj[p] = j
                            for a in range(d):
                                ps[p, a] = seg_shift[sg, a]
                        p += 1
            if not fill:
                ptr[i + 1] = p
    return pi, pj, ps


def neighbour_pairs(r, cl: CellList, support):
    """All pairs (i, j, shift) with ``|r_i - (r_j + shift)|^2 < support^2`` (float64), i == j too.

    r: (N, d) positions in the NEW order (``r[cl.order]``).  Returns i (M,) int64,
    j (M,) int64 and shift (M, d) float64 [m], sorted by i.  For tests and debugging.
    """
    r = np.ascontiguousarray(r)
    if r.dtype not in (np.float32, np.float64):
        r = r.astype(np.float64)
    return _pairs(r, cl.cell_of, cl.seg_ptr, cl.seg_start, cl.seg_end, cl.seg_shift,
                  float(support))
