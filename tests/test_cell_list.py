"""Tests for pipesph.neighbours.cell_list against a brute-force O(N^2) reference."""

import numpy as np
import pytest

import pipesph.neighbours.cell_list as cell_list_mod
from pipesph.neighbours.cell_list import (
    CellList,
    build_cell_list,
    neighbour_pairs,
    wrap_periodic,
)


# --------------------------------------------------------------------------
# reference
# --------------------------------------------------------------------------
def brute_pairs(r, support, periodic, lo, hi):
    """Set of (i, j, image...) with |r_i - (r_j + k L)|^2 < support^2, minimum image."""
    r = np.asarray(r, dtype=np.float64)
    length = np.asarray(hi, float) - np.asarray(lo, float)
    per = np.asarray(periodic, bool)
    with np.errstate(invalid="ignore"):
        diff = r[:, None, :] - r[None, :, :]
        k = np.where(per, np.round(diff / np.where(per, length, 1.0)), 0.0)
        shift = k * np.where(per, length, 0.0)
        x = r[:, None, :] - (r[None, :, :] + shift)
        mask = np.sum(x * x, axis=-1) < support * support
    ii, jj = np.nonzero(mask)
    kk = k[ii, jj].astype(np.int64)
    return {(int(i), int(j), *map(int, kv)) for i, j, kv in zip(ii, jj, kk)}


def cell_pairs(r_new, cl, support, periodic, lo, hi):
    i, j, shift = neighbour_pairs(r_new, cl, support)
    length = np.asarray(hi, float) - np.asarray(lo, float)
    per = np.asarray(periodic, bool)
    k = np.where(per, np.round(shift / np.where(per, length, 1.0)), 0.0).astype(np.int64)
    assert np.all(shift[:, ~per] == 0.0)
    out = [(int(a), int(b), *map(int, kv)) for a, b, kv in zip(i, j, k)]
    assert len(out) == len(set(out)), "a pair was listed twice"
    return set(out)


def check_structure(cl: CellList, n: int, d: int):
    assert isinstance(cl, CellList)
    for name in ("order", "cell_start", "cell_of", "seg_ptr", "seg_start", "seg_end"):
        assert getattr(cl, name).dtype == np.int64, name
    assert cl.seg_shift.dtype == np.float64 and cl.seg_shift.shape == (cl.seg_start.size, 3)
    assert cl.cell_size.shape == (d,)
    assert np.array_equal(np.sort(cl.order), np.arange(n))
    assert cl.is_identity == bool(np.array_equal(cl.order, np.arange(n)))
    assert np.all(np.diff(cl.cell_of) >= 0)
    n_occ = cl.cell_start.size - 1
    assert cl.cell_start[0] == 0 and cl.cell_start[-1] == n
    assert np.all(np.diff(cl.cell_start) > 0)  # occupied cells only
    for c in range(n_occ):
        assert np.all(cl.cell_of[cl.cell_start[c]:cl.cell_start[c + 1]] == c)
    assert cl.seg_ptr.size == n_occ + 1 and cl.seg_ptr[0] == 0
    assert cl.seg_ptr[-1] == cl.seg_start.size == cl.seg_end.size
    assert np.all(cl.seg_end > cl.seg_start)  # no empty segment
    assert np.all(cl.seg_start >= 0) and np.all(cl.seg_end <= n)


def check_candidates_unique(cl: CellList, lengths):
    """No (j, image) is a candidate of a cell twice (segments of a cell are disjoint per shift)."""
    for c in range(cl.cell_start.size - 1):
        seen = set()
        for sg in range(cl.seg_ptr[c], cl.seg_ptr[c + 1]):
            key = tuple(np.round(cl.seg_shift[sg] / lengths).astype(int))
            for j in range(cl.seg_start[sg], cl.seg_end[sg]):
                assert (j, key) not in seen
                seen.add((j, key))


def run_case(r, support, periodic, lo, hi, subdivision=1):
    r = np.array(r)
    n, d = r.shape
    cl = build_cell_list(r, support, periodic, lo, hi, subdivision)
    check_structure(cl, n, d)
    rn = r[cl.order]
    got = cell_pairs(rn, cl, support, periodic, lo, hi)
    ref = brute_pairs(rn, support, periodic, lo, hi)
    assert got == ref, (len(got), len(ref), sorted(ref - got)[:5], sorted(got - ref)[:5])
    # self pairs of every finite particle are present
    finite = np.all(np.isfinite(rn), axis=1)
    zero = (0,) * d
    assert all((i, i, *zero) in got for i in np.flatnonzero(finite))
    lengths = np.ones(3)
    lengths[:d] = np.where(periodic, np.asarray(hi, float) - np.asarray(lo, float), 1.0)
    check_candidates_unique(cl, lengths)
    # rebuilding on sorted positions is the identity and gives the same structure
    cl2 = build_cell_list(rn, support, periodic, lo, hi, subdivision)
    assert cl2.is_identity
    for name in ("cell_start", "cell_of", "seg_ptr", "seg_start", "seg_end", "seg_shift"):
        assert np.array_equal(getattr(cl2, name), getattr(cl, name)), name
    return cl, got


# --------------------------------------------------------------------------
# tests
# --------------------------------------------------------------------------
@pytest.mark.parametrize("d", [2, 3])
@pytest.mark.parametrize("sub", [1, 2])
@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_random_open(d, sub, dtype):
    rng = np.random.default_rng(10 * d + sub)
    n = 300
    r = (rng.random((n, d)) * np.array([1.0, 0.7, 0.5][:d]) - 0.2).astype(dtype)
    support = 0.15 if d == 2 else 0.25
    # box hint deliberately not covering all particles
    run_case(r, support, [False] * d, [0.0] * d, [0.5] * d, sub)


@pytest.mark.parametrize("d", [2, 3])
@pytest.mark.parametrize("sub", [1, 2])
def test_random_periodic(d, sub):
    rng = np.random.default_rng(100 + 10 * d + sub)
    n = 300
    lo = np.array([-0.3, 0.1, 2.0][:d])
    hi = lo + np.array([1.0, 0.8, 0.9][:d])
    r = lo + rng.random((n, d)) * (hi - lo)
    support = 0.17 if d == 2 else 0.26
    cl, _ = run_case(r, support, [True] * d, lo, hi, sub)
    # cell size follows floor(L / (support / s))
    ncell = np.floor((hi - lo) / (support / sub))
    np.testing.assert_allclose(cl.cell_size, (hi - lo) / ncell)


@pytest.mark.parametrize("periodic", [[True, False], [False, True], [True, False, True],
                                      [False, True, False], [False, False, True]])
@pytest.mark.parametrize("sub", [1, 2])
def test_random_mixed(periodic, sub):
    d = len(periodic)
    rng = np.random.default_rng(7 + sub + 3 * sum(periodic) + 11 * d)
    n = 250
    lo = np.zeros(d)
    hi = np.array([1.0, 0.9, 0.8][:d])
    r = rng.random((n, d)) * hi * 1.3 - 0.15 * hi
    wrap_periodic(r, periodic, lo, hi)
    run_case(r, 0.2 if d == 2 else 0.25, periodic, lo, hi, sub)


@pytest.mark.parametrize("sub", [1, 2])
def test_lattice_on_cell_borders_periodic(sub):
    # L = 1, support 0.3 -> ncell = 3 s; particles exactly on cell borders
    support = 0.3
    cl0 = build_cell_list(np.zeros((1, 2)), support, [True, True], [0, 0], [1, 1], sub)
    h = cl0.cell_size[0] / 4.0
    g = np.arange(round(1.0 / h)) * h
    x, y = np.meshgrid(g, g)
    r = np.stack([x.ravel(), y.ravel()], 1)
    assert r.max() < 1.0
    run_case(r, support, [True, True], [0, 0], [1, 1], sub)


@pytest.mark.parametrize("sub", [1, 2])
def test_lattice_on_cell_borders_open(sub):
    dx = 0.025
    support = 4 * dx
    g = np.arange(-8, 24) * dx
    x, y = np.meshgrid(g, g[:10])
    r = np.stack([x.ravel(), y.ravel()], 1)
    run_case(r, support, [False, False], [0, 0], [0.5, 0.5], sub)
    run_case(r.astype(np.float32), support, [False, False], [0, 0], [0.5, 0.5], sub)


def test_near_tie_pairs_on_borders():
    """Pairs just inside the support, anchored exactly on cell borders and the box edge."""
    support = 0.1
    pts = []
    cl0 = build_cell_list(np.zeros((1, 2)), support, [False, True], [0, 0], [1, 1])
    c = cl0.cell_size
    for k in range(-3, 4):
        for eps in (1e-15, 1e-13, 1e-10, 0.0):
            x0 = k * c[0]
            pts += [[x0, 0.5], [x0 + support * (1 - eps), 0.5]]
            pts += [[x0 - support * (1 - eps), 0.3], [x0, 0.3]]
    # periodic y: edge at 0 and just below 1
    for eps in (1e-15, 1e-12, 0.0):
        pts += [[2.0, 0.0], [2.0, np.nextafter(1.0, 0.0)],
                [3.0, 0.0], [3.0, 1.0 - support * (1 - eps)]]
    # a comb of float neighbours of multiples of the support along open x: some pairs
    # sit s + 1 cells apart when cells are exactly support / s wide (no round-off guard)
    for k in range(-12, 13):
        x = k * support
        pts += [[np.nextafter(x, -np.inf), 0.7], [x, 0.7], [np.nextafter(x, np.inf), 0.7]]
    pts += [[0.7999999999999999, 0.9], [0.8999999999999999, 0.9]]
    r = np.array(pts)
    wrap_periodic(r, [False, True], [0, 0], [1, 1])
    run_case(r, support, [False, True], [0, 0], [1, 1])
    run_case(r, support, [False, True], [0, 0], [1, 1], 2)
    # the same comb on a periodic axis whose length is an exact multiple of the support
    comb = []
    for k in range(11):
        x = k * support
        comb += [[np.nextafter(x, -np.inf), 0.5], [x, 0.5], [np.nextafter(x, np.inf), 0.5]]
    r = np.array(comb)
    wrap_periodic(r, [True, True], [0, 0], [1, 1])
    for sub in (1, 2, 3):
        run_case(r, support, [True, True], [0, 0], [1, 1], sub)


@pytest.mark.parametrize("d", [2, 3])
def test_far_particles_and_nan(d):
    rng = np.random.default_rng(5 + d)
    base = rng.random((120, d)) * 0.6
    far1 = 1e6 + rng.random((15, d)) * 0.2  # a cluster far away
    far2 = -1e9 + rng.random((15, d)) * 0.2  # another one, beyond the clip range
    far3 = np.full((3, d), 1e12)  # three particles on top of each other
    bad = np.array([[np.nan] * d, [np.inf] + [0.1] * (d - 1), [0.2] + [-np.inf] * (d - 1)])
    r = np.concatenate([base, far1, far2, far3, bad])
    r = r[rng.permutation(len(r))]
    cl, got = run_case(r, 0.15, [False] * d, [0.0] * d, [0.6] * d)
    # sparse: memory proportional to N, not to the bounding box
    assert cl.cell_start.size <= len(r) + 1
    assert cl.seg_start.size <= len(r) * 3 ** (d - 1)
    # the coincident far particles see each other
    rn = r[cl.order]
    idx = np.flatnonzero(np.all(rn == 1e12, axis=1))
    assert all((int(a), int(b), *([0] * d)) in got for a in idx for b in idx)


@pytest.mark.parametrize("d", [2, 3])
def test_far_from_box_hint_recentres(d):
    """When most particles are beyond the clip range from box_lo, cells re-centre on them."""
    rng = np.random.default_rng(11)
    r = 3e6 + rng.random((200, d)) * 0.8
    r[:3] = 0.0  # a few particles near the hint
    cl, _ = run_case(r, 0.1, [False] * d, [0.0] * d, [1.0] * d)
    assert cl.cell_start.size - 1 > 50  # not all in one clipped cell


def test_periodic_nan_does_not_crash():
    rng = np.random.default_rng(3)
    r = rng.random((100, 2))
    r[7] = np.nan
    r[8, 0] = np.inf
    wrap_periodic(r, [True, True], [0, 0], [1, 1])
    assert np.isnan(r[7]).all() and np.isnan(r[8, 0])
    run_case(r, 0.2, [True, True], [0, 0], [1, 1])


def test_segment_counts_are_minimal():
    dx = 0.01
    g = (np.arange(40) + 0.5) * dx
    x, y = np.meshgrid(g, g)
    r2 = np.stack([x.ravel(), y.ravel()], 1)
    for sub in (1, 2):
        rows = 2 * sub + 1
        cl = build_cell_list(r2, 4 * dx, [False, False], [0, 0], [0.4, 0.4], sub)
        nseg = np.diff(cl.seg_ptr)
        assert nseg.max() == rows  # one segment per x-row
        cl = build_cell_list(r2, 4 * dx, [True, True], [0, 0], [0.4, 0.4], sub)
        nseg = np.diff(cl.seg_ptr)
        assert nseg.min() == rows and nseg.max() == 2 * rows  # wrapped x-rows are split
    g3 = (np.arange(12) + 0.5) * dx
    x, y, z = np.meshgrid(g3, g3, g3)
    r3 = np.stack([x.ravel(), y.ravel(), z.ravel()], 1)
    cl = build_cell_list(r3, 3 * dx, [False] * 3, [0] * 3, [0.12] * 3)
    assert np.diff(cl.seg_ptr).max() == 9
    # an x-narrow domain: whole rows are contiguous and merge into fewer segments
    r1 = np.stack([np.full(50, 0.005), (np.arange(50) + 0.5) * dx], 1)
    cl = build_cell_list(r1, 4 * dx, [False, False], [0, 0], [0.01, 0.5])
    assert np.diff(cl.seg_ptr).max() == 1


@pytest.mark.parametrize("periodic", [[False, False], [True, False, True]])
def test_parallel_path_matches_serial(monkeypatch, periodic):
    d = len(periodic)
    rng = np.random.default_rng(21 + d)
    lo, hi = np.zeros(d), np.ones(d)
    r = rng.random((400, d))
    serial = build_cell_list(r, 0.2, periodic, lo, hi)
    monkeypatch.setattr(cell_list_mod, "PARALLEL_MIN_PARTICLES", 0)
    r2 = r * 1.4 - 0.2
    wrap_periodic(r2, periodic, lo, hi)  # parallel wrap
    run_case(r, 0.2, periodic, lo, hi)
    par = build_cell_list(r, 0.2, periodic, lo, hi)
    for name in ("order", "cell_start", "cell_of", "seg_ptr", "seg_start", "seg_end",
                 "seg_shift", "cell_size"):
        assert np.array_equal(getattr(par, name), getattr(serial, name)), name
    monkeypatch.setattr(cell_list_mod, "PARALLEL_MIN_PARTICLES", 10**9)
    r3 = r * 1.4 - 0.2
    wrap_periodic(r3, periodic, lo, hi)
    assert np.array_equal(r2, r3)


def test_box_too_small():
    r = np.zeros((4, 2))
    with pytest.raises(ValueError, match="box"):
        build_cell_list(r, 0.4, [True, False], [0, 0], [1.0, 1.0])  # 2.5 supports, s = 1
    # s = 2 needs only 2.5 supports
    cl = build_cell_list(r, 0.38, [True, False], [0, 0], [1.0, 1.0], subdivision=2)
    assert cl.cell_size[0] == pytest.approx(0.2)
    with pytest.raises(ValueError, match="box"):
        build_cell_list(r, 0.41, [False, True], [0, 0], [1.0, 1.0], subdivision=2)
    cl = build_cell_list(r, 1.0 / 3.0, [True, True], [0, 0], [1.0, 1.0])  # exactly 3 cells
    assert cl.cell_size[0] == pytest.approx(1.0 / 3.0)


def test_periodic_tie_uses_one_cell_less():
    """A box holding exactly n cells of support/s gets n - 1 (round-off guard), never < 2s+1."""
    r = np.zeros((2, 2))
    cl = build_cell_list(r, 0.25, [True, True], [0, 0], [1.0, 1.5])
    np.testing.assert_allclose(cl.cell_size, [1.0 / 3.0, 1.5 / 5.0])
    cl = build_cell_list(r, 0.125, [True, False], [0, 0], [1.0, 1.0], subdivision=2)
    np.testing.assert_allclose(cl.cell_size[0], 1.0 / 15.0)
    assert cl.cell_size[1] >= 0.0625


def test_bad_arguments():
    r = np.zeros((4, 2))
    with pytest.raises(ValueError):
        build_cell_list(np.zeros((4, 4)), 0.1, [False] * 4, [0] * 4, [1] * 4)
    with pytest.raises(ValueError):
        build_cell_list(r, 0.0, [False, False], [0, 0], [1, 1])
    with pytest.raises(ValueError):
        build_cell_list(r, 0.1, [False, False], [0, 0], [1, 1], subdivision=0)
    with pytest.raises(ValueError):
        build_cell_list(r, 0.1, [True, False], [0, 0], [0, 1])


def test_order_is_stable_permutation_and_identity():
    rng = np.random.default_rng(1)
    r = rng.random((400, 2))
    cl = build_cell_list(r, 0.1, [False, False], [0, 0], [1, 1])
    assert not cl.is_identity
    assert np.array_equal(np.sort(cl.order), np.arange(400))
    for c in range(cl.cell_start.size - 1):  # stable: original order kept within a cell
        seg = cl.order[cl.cell_start[c]:cl.cell_start[c + 1]]
        assert np.all(np.diff(seg) > 0)
    cl2 = build_cell_list(r[cl.order], 0.1, [False, False], [0, 0], [1, 1])
    assert cl2.is_identity and np.array_equal(cl2.order, np.arange(400))


def test_radix_argsort_is_stable_argsort():
    rng = np.random.default_rng(4)
    for span in (1, 7, 2**20, 2**45, 2**62):
        k = rng.integers(0, span, 3000)
        order, sk = cell_list_mod._radix_argsort(k)
        assert np.array_equal(order, np.argsort(k, kind="stable"))
        assert np.array_equal(sk, k[order])
    order, sk = cell_list_mod._radix_argsort(np.array([5], dtype=np.int64))
    assert order.tolist() == [0] and sk.tolist() == [5]


def test_nearly_sorted_input():
    """A few particles moved after a reorder (timsort path) and many (radix path)."""
    rng = np.random.default_rng(8)
    r = rng.random((500, 2))
    cl = build_cell_list(r, 0.1, [True, True], [0, 0], [1, 1])
    rs = r[cl.order]
    for n_moved in (3, 200):
        r2 = rs.copy()
        idx = rng.choice(500, n_moved, replace=False)
        r2[idx] += rng.normal(0.0, 0.05, (n_moved, 2))
        wrap_periodic(r2, [True, True], [0, 0], [1, 1])
        cl2, _ = run_case(r2, 0.1, [True, True], [0, 0], [1, 1])
        assert not cl2.is_identity


def test_tiny_inputs():
    for n in (0, 1):
        r = np.full((n, 3), 0.5)
        cl = build_cell_list(r, 0.1, [True, False, False], [0] * 3, [1] * 3)
        check_structure(cl, n, 3)
        i, _j, s = neighbour_pairs(r[cl.order], cl, 0.1)
        assert len(i) == n and s.shape == (n, 3)


def test_wrap_periodic():
    lo, hi = np.array([-0.5, 0.0]), np.array([0.5, 0.1])
    vals = [-0.5, 0.5, 0.5 + 3.0, -0.5 - 1e-20, -0.5 - 1e-17, 0.4999999999999999, -1e12, 7.25]
    r = np.stack([np.array(vals), np.full(len(vals), 0.05)], 1)
    r0 = r.copy()
    wrap_periodic(r, [True, False], lo, hi)
    assert np.all(r[:, 0] >= lo[0]) and np.all(r[:, 0] < hi[0])
    assert np.array_equal(r[:, 1], r0[:, 1])
    moved = (r[:, 0] - r0[:, 0])[np.abs(r0[:, 0]) < 1e3]  # whole box lengths (L = 1)
    assert np.allclose(moved, np.round(moved), atol=1e-12)
    lo32 = np.array([0.1, 0.0])
    hi32 = np.array([1.1, 1.0])
    r32 = np.array([[1.1, 0.0], [0.1 - 1e-9, 0.5], [-0.9, 0.5], [2.1, 0.2]], dtype=np.float32)
    wrap_periodic(r32, [True, True], lo32, hi32)
    assert r32.dtype == np.float32
    assert np.all(r32.astype(np.float64) >= lo32) and np.all(r32.astype(np.float64) < hi32)
