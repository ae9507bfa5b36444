"""The nearest-neighbour distance (``term.nearest_neighbour``, a "min" term of the fused loop)
and the run diagnostic ``min_pair_distance`` in series.nc.

Checked against a brute-force distance over all pairs and their periodic images, in 2-D and
3-D, periodic and free blobs, with both loops (ordered pairs and each pair once) and mixed
with summing terms (which must not change).
"""
from __future__ import annotations

import itertools

import numpy as np
import pytest
import xarray as xr
from conftest import PIPELINES
from test_pairs_once import copy_state, random_set, run_group

from pipesph.cli import main
from pipesph.neighbours.fused_loop import generate_source, generate_source_once
from pipesph.physics.pair_terms import nearest_neighbour_pair
from pipesph.testing import in_original_order, registry


def brute_force_r_min(r, box, support):
    """min_{j != i, |r_ij| < support} |r_ij| over the periodic images (inf if none)."""
    n, d = r.shape
    best = np.full(n, np.inf)
    shifts = [np.zeros(d)]
    if box.periodic.any():
        ranges = [(-1, 0, 1) if box.periodic[a] else (0,) for a in range(d)]
        shifts = [np.array(s) * box.length for s in itertools.product(*ranges)]
    for s in shifts:
        diff = r[:, None, :] - (r[None, :, :] + s)
        dist = np.sqrt((diff ** 2).sum(-1))
        np.fill_diagonal(dist, np.inf) if not np.any(s) else None
        dist[dist >= support] = np.inf
        best = np.minimum(best, dist.min(axis=1))
    return best


@pytest.mark.tool("term.nearest_neighbour")
@pytest.mark.parametrize("ndim", [2, 3])
@pytest.mark.parametrize("kind", ["periodic", "blob"])
@pytest.mark.parametrize("pairs", ["both", "once"])
def test_nearest_neighbour_equals_brute_force(ndim, kind, pairs):
    state = random_set(ndim, kind, seed=3)
    r0 = state.fields["r"].copy()
    support = state.scalars["support"]
    run_group(state, ["term.nearest_neighbour", "term.shepard"], pairs)
    got = in_original_order(state, "r_min")
    want = brute_force_r_min(r0, state.box, support)
    assert np.isfinite(want).all()
    # a min takes no sums: only the distances' round-off (the loop subtracts the periodic
    # shift from r_i, the brute force adds it to r_j)
    np.testing.assert_allclose(got, want, rtol=1e-14, atol=0)


def test_isolated_particle_has_no_nearest_neighbour():
    state = random_set(2, "blob", seed=1)
    r = state.fields["r"]
    r[0] = (0.999, 0.999)  # far from the disc, alone in its cells
    run_group(state, ["term.nearest_neighbour"], "once")
    assert np.isinf(in_original_order(state, "r_min")[0])
    assert np.isfinite(in_original_order(state, "r_min")[1:]).all()


@pytest.mark.parametrize("pairs", ["both", "once"])
def test_a_min_term_leaves_the_sums_unchanged(pairs):
    base = random_set(2, "periodic", seed=5)
    alone, mixed = copy_state(base), copy_state(base)
    terms = ["term.shepard_gradient", "term.velocity_divergence", "term.pressure_gradient"]
    run_group(alone, terms, pairs)
    run_group(mixed, terms[:1] + ["term.nearest_neighbour"] + terms[1:], pairs)
    for name in ("grad_gamma", "div_u", "grad_p"):
        assert np.array_equal(in_original_order(alone, name), in_original_order(mixed, name))


def test_sum_only_loops_generate_what_they_did_without_the_combine_option():
    """Appending combine = "sum" to a term tuple changes no text (cached loops stay valid)."""
    kernel = registry().kernel("wendland_quintic")
    plain = [(nearest_neighbour_pair, 0, 0, [False])]
    summed = [(nearest_neighbour_pair, 0, 0, [False], "sum")]
    assert generate_source(2, kernel, plain) == generate_source(2, kernel, summed)
    assert generate_source_once(2, kernel, plain, ["symmetric"]) == \
        generate_source_once(2, kernel, summed, ["symmetric"])
    with pytest.raises(ValueError, match="combine"):
        generate_source(2, kernel, [(nearest_neighbour_pair, 0, 0, [False], "max")])


@pytest.mark.tool("diagnostic.min_pair_distance")
def test_the_diagnostic_is_the_smallest_r_min_over_dx():
    from pipesph.testing import make_state, run_tool

    st = make_state(2, r=np.zeros((4, 2)), r_min=np.array([0.3, 0.2, np.inf, 0.5]),
                    scalars={"dx": 0.4, "t": 0.0, "step": 0})
    run_tool("diagnostic.min_pair_distance", st)
    assert st.scalars["min_pair_distance"] == 0.2 / 0.4


def test_every_run_records_the_min_pair_distance(tmp_path):
    out = tmp_path / "run"
    assert main(["run", str(PIPELINES / "heun.toml"), "--set", "nx=12", "--set",
                 "t_end=0.004", "--out", str(out), "-qq"]) == 0
    with xr.open_dataset(out / "series.nc") as ds:
        d = ds["min_pair_distance"]
        assert d.attrs["units"] == "1" and "dx" in d.attrs["long_name"]
        values = d.values
    assert values[0] == pytest.approx(1.0, rel=1e-12)  # the initial lattice
    assert np.all((values > 0.5) & (values <= 1.0 + 1e-12))
    assert np.all(np.diff(values) < 0.0)  # the two jets approach: the closest pair closes in
