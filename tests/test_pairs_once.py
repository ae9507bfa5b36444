"""Each pair once (``sph.interactions`` with ``pairs = "once"``) against the ordered-pair loop.

Random periodic and free-surface particle sets, 2-D and 3-D, every built-in pair term: the
each-pair-once loop must equal the ordered-pair loop (``pairs = "both"``) to round-off
(max |once - both| / max |both| < 1e-12 per field, float64), be bit-for-bit reproducible for
one thread count, and leave one-sided (plugin-like) terms on the ordered-pair loop.
"""
from __future__ import annotations

import numba
import numpy as np
import pytest

from pipesph.engine.state import Box
from pipesph.engine.tool import PairTerm
from pipesph.engine.variables import Field
from pipesph.physics.pair_terms import Shepard, ShepardGradient, shepard_pair
from pipesph.testing import context, in_original_order, make_tool, rates_state, run_tool

EPS_REL = 1e-12
TERMS = ["term.shepard", "term.shepard_gradient", "term.velocity_divergence",
         "term.pressure_gradient", ("term.viscosity_morris", {"eta2": 0.01})]
TERMS_MC = [("term.viscosity_monaghan_cleary", {"eta2": 0.01})]
OUTPUTS = {"term.shepard": "gamma", "term.shepard_gradient": "grad_gamma",
           "term.velocity_divergence": "div_u", "term.pressure_gradient": "grad_p",
           "term.viscosity_morris": "lap_u", "term.viscosity_monaghan_cleary": "lap_u"}


def random_set(ndim, kind, seed, n_side=None, precision="float64"):
    """A jittered lattice (random m, rho, u, p) in a periodic box or as a free blob."""
    rng = np.random.default_rng(seed)
    n_side = n_side or (24 if ndim == 2 else 10)
    dx = 1.0 / n_side
    grid = np.stack(np.meshgrid(*[np.arange(n_side)] * ndim, indexing="ij"), -1)
    r = (grid.reshape(-1, ndim) + 0.5) * dx
    r += 0.3 * dx * rng.uniform(-1.0, 1.0, r.shape)
    if kind == "periodic":
        box = Box(np.zeros(ndim), np.ones(ndim), np.ones(ndim, dtype=bool))
    else:  # a disc / ball with a free surface, open box
        r = r[np.linalg.norm(r - 0.5, axis=1) < 0.45]
        box = Box(np.zeros(ndim), np.ones(ndim), np.zeros(ndim, dtype=bool))
    n = r.shape[0]
    u = rng.standard_normal((n, ndim))
    rho = 1.0 + 0.05 * rng.standard_normal(n)
    m = dx**ndim * (1.0 + 0.2 * rng.uniform(-1.0, 1.0, n))
    p = 100.0 * rng.standard_normal(n)
    h = 1.3 * dx if ndim == 2 else 1.2 * dx
    return rates_state(r, u, rho, m, box, h=h, p=p, precision=precision)


def run_group(state, terms, pairs):
    """Search + one group of ``terms`` (names, (name, params) or PairTerm classes)."""
    ctx = context(state.ndim, state.real.name)
    run_tool("neighbours.cell_list", state, ctx)
    body = []
    for k, term in enumerate(terms):
        name, params = (term, {}) if not isinstance(term, tuple) else term
        body.append(make_tool(name, ctx, id=f"term{k}", **params))
    group = make_tool("sph.interactions", ctx, body=body, id="sums", pairs=pairs)
    run_tool(group, state, ctx)
    return group


def copy_state(state):
    new = rates_state(in_original_order(state, "r"), in_original_order(state, "u"),
                      in_original_order(state, "rho"), in_original_order(state, "m"),
                      state.box, h=state.scalars["h"], p=in_original_order(state, "p"),
                      precision=state.real.name)
    return new


def compare(ndim, kind, terms, seed=0, precision="float64"):
    base = random_set(ndim, kind, seed, precision=precision)
    st_both, st_once = copy_state(base), copy_state(base)
    g_both = run_group(st_both, terms, "both")
    g_once = run_group(st_once, terms, "once")
    assert g_both.symmetries() is None and g_once.symmetries() is not None
    out = {}
    for term in terms:
        name = term if isinstance(term, str) else term[0]
        field = OUTPUTS[name]
        a = np.asarray(in_original_order(st_once, field), dtype=float)
        b = np.asarray(in_original_order(st_both, field), dtype=float)
        scale = np.max(np.abs(b))
        assert scale > 0.0
        out[name] = float(np.max(np.abs(a - b)) / scale)
    return out


@pytest.mark.parametrize("ndim", [2, 3])
@pytest.mark.parametrize("kind", ["periodic", "free"])
def test_once_equals_both(ndim, kind):
    diffs = compare(ndim, kind, TERMS, seed=ndim)
    diffs.update(compare(ndim, kind, TERMS_MC, seed=ndim + 10))
    print(f"\n{ndim}-D {kind}: " + ", ".join(f"{k} {v:.2e}" for k, v in diffs.items()))
    assert set(diffs) == set(OUTPUTS)
    for name, d in diffs.items():
        assert d < EPS_REL, (name, d)


def test_once_equals_both_float32():
    diffs = compare(2, "periodic", TERMS, seed=5, precision="float32")
    for name, d in diffs.items():
        assert d < 1e-5, (name, d)


def test_once_bitwise_reproducible_and_thread_count():
    base = random_set(2, "periodic", 7)
    runs = []
    threads = numba.get_num_threads()
    try:
        for nt in (threads, threads, 1):
            numba.set_num_threads(nt)
            st = copy_state(base)
            run_group(st, TERMS, "once")
            runs.append({f: in_original_order(st, f).copy() for f in set(OUTPUTS.values())
                         if f in st.fields})
    finally:
        numba.set_num_threads(threads)
    for f in runs[0]:
        assert np.array_equal(runs[0][f], runs[1][f]), f  # same thread count: bit for bit
        scale = np.max(np.abs(runs[0][f]))
        assert np.max(np.abs(runs[0][f] - runs[2][f])) <= EPS_REL * scale, f


def test_default_is_once_for_declared_terms():
    st = random_set(2, "free", 3)
    group = run_group(st, TERMS, "auto")
    assert group.symmetries() == ["swap"] * len(TERMS)


class OneSided(PairTerm):
    """A term that declares no ``pair_symmetry`` (as a plugin term): today's path."""

    name = "test.one_sided_shepard"
    pair = shepard_pair
    reads = ("m", "rho")
    writes = (Field("gamma", units="1", doc="Shepard factor"),)


class ExactAntisymmetric(ShepardGradient):
    """V_j gw r_ij is exactly antisymmetric when every V is the same."""

    name = "test.antisymmetric_gradient"
    pair_symmetry = "antisymmetric"


class ExactSymmetric(Shepard):
    name = "test.symmetric_shepard"
    pair_symmetry = "symmetric"


def test_one_sided_terms_keep_ordered_pairs():
    st = random_set(2, "free", 4)
    group = run_group(st, [OneSided, "term.shepard_gradient"], "auto")
    assert group.symmetries() is None
    gamma = in_original_order(st, "gamma").copy()
    st2 = copy_state(st)
    run_group(st2, ["term.shepard", "term.shepard_gradient"], "both")
    assert np.array_equal(gamma, in_original_order(st2, "gamma"))
    with pytest.raises(ValueError, match="one-sided"):
        run_group(copy_state(st), [OneSided], "once")


def test_exact_symmetry_declarations_use_a_sign():
    base = random_set(3, "periodic", 9)
    m = in_original_order(base, "m")
    rho = in_original_order(base, "rho")
    vol = np.full(m.shape, float(np.mean(m / rho)))
    base.fields["m"][:] = vol * base.fields["rho"]  # uniform volumes: exact (anti)symmetry
    st_a, st_b = copy_state(base), copy_state(base)
    run_group(st_a, [ExactSymmetric, ExactAntisymmetric], "once")
    run_group(st_b, ["term.shepard", "term.shepard_gradient"], "both")
    for f in ("gamma", "grad_gamma"):
        a, b = in_original_order(st_a, f), in_original_order(st_b, f)
        assert np.max(np.abs(a - b)) < EPS_REL * np.max(np.abs(b)), f


@pytest.mark.parametrize("kind", ["periodic", "free"])
def test_many_chunks(kind, monkeypatch):
    """Many small chunks (odd size): same sums to round-off."""
    from pipesph.tools import interactions as groups

    base = random_set(2, kind, 11)
    st_both = copy_state(base)
    run_group(st_both, TERMS, "both")
    monkeypatch.setattr(groups, "CHUNK_SIZE", 37)
    st_once = copy_state(base)
    run_group(st_once, TERMS, "once")
    for f in set(OUTPUTS.values()):
        a, b = in_original_order(st_once, f), in_original_order(st_both, f)
        assert np.max(np.abs(a - b)) < EPS_REL * np.max(np.abs(b)), f


def test_results_do_not_depend_on_the_thread_count(monkeypatch):
    """Chunks have a fixed size, so 1 and 2 threads give bit-identical sums (resume on a
    machine with another core count repeats the run)."""
    from pipesph.tools import interactions as groups

    monkeypatch.setattr(groups, "CHUNK_SIZE", 50)  # several chunks at this size
    base = random_set(2, "periodic", 5)
    before = numba.get_num_threads()
    results = []
    try:
        for threads in (1, min(2, numba.config.NUMBA_NUM_THREADS)):
            numba.set_num_threads(threads)
            st = copy_state(base)
            run_group(st, TERMS, "once")
            results.append({f: in_original_order(st, f) for f in set(OUTPUTS.values())})
    finally:
        numba.set_num_threads(before)
    for f in results[0]:
        assert np.array_equal(results[0][f], results[1][f]), f
