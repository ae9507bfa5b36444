"""Throughput of one full WC-SPH rates evaluation on 2-D jets-like lattices.

One evaluation = cell-list search (wrap + binning + reorder) + ONE fused interaction group
(shepard_gradient, velocity_divergence, pressure_gradient, shepard) + ``sph.rates`` (k = 2),
quintic Wendland, h/dx = 2. Also measured: the group with an extra pair term
(``term.viscosity_morris``) fused into it, against the same term run as a second group
(= a second neighbour pass).

    python benchmarks/bench_rates.py                    # N = 10k, 40k, 160k
    python benchmarks/bench_rates.py --sizes 10000 --repeat 9 --csv out.csv
    NUMBA_NUM_THREADS=4 python benchmarks/bench_rates.py

Timings are medians over ``--repeat`` evaluations after warm-up (the first call compiles
the fused loops; they are cached on disk under $PIPESPH_CACHE_DIR). Between evaluations the
positions get a tiny random displacement (1e-3 dx, not timed) so that every search really
bins and sorts a changed particle set, as in a time step.
"""
from __future__ import annotations

import argparse
import csv
import statistics
import sys
import time

import numba
import numpy as np

from pipesph.cases.base import lattice
from pipesph.engine.state import Box
from pipesph.testing import context, make_tool, rates_state, run_tool

BASE_TERMS = ["term.shepard_gradient", "term.velocity_divergence", "term.pressure_gradient",
              "term.shepard"]
EXTRA_TERM = ("term.viscosity_morris", {"eta2": 0.01})
H_OVER_DX = 2.0
C0 = 100.0


def jets_state(n_target: int, seed: int = 0):
    """Two jets 2H x L (L = H = 1) touching at y = 0, nx = sqrt(N) particles across 2H."""
    nx = max(4, round(float(np.sqrt(n_target))))
    nx += nx % 2
    dx = 2.0 / nx
    ny = nx // 2
    upper = lattice((nx, ny), dx, (-1.0, 0.0))
    lower = lattice((nx, ny), dx, (-1.0, -ny * dx))
    r = np.concatenate([upper, lower])
    n = r.shape[0]
    u = np.zeros_like(r)
    u[: len(upper), 1] = -1.0
    u[len(upper):, 1] = 1.0
    rng = np.random.default_rng(seed)
    rho = 1.0 + 1e-4 * rng.standard_normal(n)
    p = C0**2 * (rho - 1.0)
    m = np.full(n, dx * dx)
    box = Box(np.array([-1.0, -1.0]), np.array([1.0, 1.0]), np.zeros(2, bool))
    state = rates_state(r, u, rho, m, box, kernel="wendland_quintic", h=H_OVER_DX * dx, p=p)
    return state, dx


def group(ctx, terms, gid):
    body = [make_tool(name, ctx, id=f"{gid}_t{k}", **params)
            for k, (name, params) in enumerate((t, {}) if isinstance(t, str) else t
                                                for t in terms)]
    return make_tool("sph.interactions", ctx, body=body, id=gid)


class Evaluation:
    """The tools of one evaluation, built once and reused."""

    def __init__(self, state):
        self.state = state
        ctx = context(state.ndim, state.real.name)
        self.search = make_tool("neighbours.cell_list", ctx)
        self.base = group(ctx, BASE_TERMS, "base")
        self.fused = group(ctx, BASE_TERMS + [EXTRA_TERM], "fused")
        self.extra = group(ctx, [EXTRA_TERM], "extra")
        self.rates = make_tool("sph.rates", ctx, k=2.0)

    def run(self, tool) -> float:
        t0 = time.perf_counter()
        run_tool(tool, self.state)
        return time.perf_counter() - t0


def bench_size(n_target: int, repeat: int, seed: int = 0) -> dict:
    state, dx = jets_state(n_target, seed)
    ev = Evaluation(state)
    rng = np.random.default_rng(seed + 1)

    def jiggle():
        state.fields["r"] += 1e-3 * dx * rng.uniform(-1.0, 1.0, state.fields["r"].shape)

    # warm-up: compile (or load) every loop and touch every array
    for _ in range(2):
        for tool in (ev.search, ev.base, ev.fused, ev.extra, ev.rates):
            ev.run(tool)

    keys = ("search", "group", "rates", "total", "group_fused_extra", "group_plus_pass",
            "d_fused", "d_pass")
    samples = {k: [] for k in keys}
    for _ in range(repeat):
        jiggle()
        t_search = ev.run(ev.search)
        t_group = ev.run(ev.base)
        t_rates = ev.run(ev.rates)
        # the same group with one more term, fused vs as a second neighbour pass
        t_fused = ev.run(ev.fused)
        t_pass = ev.run(ev.base) + ev.run(ev.extra)
        for key, val in (("search", t_search), ("group", t_group), ("rates", t_rates),
                         ("total", t_search + t_group + t_rates),
                         ("group_fused_extra", t_fused), ("group_plus_pass", t_pass),
                         ("d_fused", t_fused - t_group), ("d_pass", t_pass - t_group)):
            samples[key].append(val)
    med = {k: statistics.median(v) for k, v in samples.items()}
    n = state.n
    return {
        "N": n,
        "nx": round(2.0 / dx),
        "threads": numba.get_num_threads(),
        "evals_per_s": n / med["total"],
        "best_evals_per_s": n / min(samples["total"]),
        "t_total_ms": 1e3 * med["total"],
        "t_total_min_ms": 1e3 * min(samples["total"]),
        "t_search_ms": 1e3 * med["search"],
        "t_group_ms": 1e3 * med["group"],
        "t_rates_ms": 1e3 * med["rates"],
        "t_group_fused_extra_ms": 1e3 * med["group_fused_extra"],
        "t_group_plus_pass_ms": 1e3 * med["group_plus_pass"],
        # paired (same iteration) differences to the plain group, median
        "extra_fused_ms": 1e3 * med["d_fused"],
        "extra_pass_ms": 1e3 * med["d_pass"],
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[10_000, 40_000, 160_000])
    ap.add_argument("--repeat", type=int, default=15, help="timed evaluations per size")
    ap.add_argument("--threads", type=int, default=None, help="numba threads (default: all)")
    ap.add_argument("--csv", default=None, help="also write the table to this CSV file")
    args = ap.parse_args(argv)
    if args.threads:
        numba.set_num_threads(args.threads)

    print(f"pipesph rates benchmark: 2-D jets lattice, wendland_quintic, h/dx = {H_OVER_DX}, "
          f"float64, numba {numba.__version__}, threads = {numba.get_num_threads()} "
          f"(NUMBA_NUM_THREADS), median of {args.repeat}")
    rows = []
    for n in args.sizes:
        t0 = time.perf_counter()
        row = bench_size(n, args.repeat)
        rows.append(row)
        print(f"  N = {row['N']}: done in {time.perf_counter() - t0:.1f} s", file=sys.stderr)

    head = (f"{'N':>8} {'evals/s':>10} {'best':>9} {'total ms':>9} {'search':>8} {'group':>8} "
            f"{'rates':>7} | {'grp+fused':>9} {'grp+pass':>9} {'+term fused':>11} "
            f"{'+term pass':>10}")
    print()
    print("one evaluation = search + group(4 terms) + rates;  times in ms (median); "
          "evals/s = N / median time of a whole evaluation, best = N / fastest one")
    print("grp+fused: group with viscosity_morris fused in;  grp+pass: group, then morris as "
          "a second group")
    print(head)
    print("-" * len(head))
    for r in rows:
        print(f"{r['N']:>8} {r['evals_per_s']:>10.3g} {r['best_evals_per_s']:>9.3g} "
              f"{r['t_total_ms']:>9.2f} "
              f"{r['t_search_ms']:>8.2f} {r['t_group_ms']:>8.2f} {r['t_rates_ms']:>7.3f} | "
              f"{r['t_group_fused_extra_ms']:>9.2f} {r['t_group_plus_pass_ms']:>9.2f} "
              f"{r['extra_fused_ms']:>11.2f} {r['extra_pass_ms']:>10.2f}")
    print()
    for r in rows:
        tot = r["t_search_ms"] + r["t_group_ms"] + r["t_rates_ms"]  # medians of the parts
        print(f"N = {r['N']}: split search {100 * r['t_search_ms'] / tot:.0f}% / group "
              f"{100 * r['t_group_ms'] / tot:.0f}% / rates {100 * r['t_rates_ms'] / tot:.0f}%; "
              f"extra term fused costs {r['extra_fused_ms']:.2f} ms, as a second pass "
              f"{r['extra_pass_ms']:.2f} ms")
    if args.csv:
        with open(args.csv, "w", newline="") as fh:
            writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
            writer.writeheader()
            writer.writerows(rows)
        print(f"wrote {args.csv}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
