"""Throughput of one full WC-SPH rates evaluation on 2-D jets-like lattices.

One evaluation = cell-list search (wrap + binning + reorder) + ONE fused interaction group
(shepard_gradient, velocity_divergence, pressure_gradient, shepard) + ``sph.rates`` (k = 2),
quintic Wendland, h/dx = 2. Also measured: the group with an extra pair term
(``term.viscosity_morris``) fused into it, against the same term run as a second group
(= a second neighbour pass).

    python benchmarks/bench_rates.py                    # N = 10k, 40k, 160k
    python benchmarks/bench_rates.py --sizes 10000 --repeat 9 --csv out.csv
    NUMBA_NUM_THREADS=4 python benchmarks/bench_rates.py
    python benchmarks/bench_rates.py --pairs both       # the table above, ordered-pair loop

Old path against new path (``sph.interactions`` with ``pairs = "both"``, every ordered
pair, against ``pairs = "once"``, each pair once), side by side, interleaved in one loop::

    python benchmarks/bench_rates.py --compare --sizes 40000 --h-over-dx 2 4 \
        --precision float64 float32 --thread-counts 1 2 --repeat 9 --csv cmp.csv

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


def jets_state(n_target: int, seed: int = 0, h_over_dx: float = H_OVER_DX,
               precision: str = "float64"):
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
    state = rates_state(r, u, rho, m, box, kernel="wendland_quintic", h=h_over_dx * dx, p=p,
                        precision=precision)
    return state, dx


def group(ctx, terms, gid, pairs="auto"):
    body = [make_tool(name, ctx, id=f"{gid}_t{k}", **params)
            for k, (name, params) in enumerate((t, {}) if isinstance(t, str) else t
                                                for t in terms)]
    return make_tool("sph.interactions", ctx, body=body, id=gid, pairs=pairs)


class Evaluation:
    """The tools of one evaluation, built once and reused."""

    def __init__(self, state, pairs="auto"):
        self.state = state
        ctx = context(state.ndim, state.real.name)
        self.search = make_tool("neighbours.cell_list", ctx)
        self.base = group(ctx, BASE_TERMS, "base", pairs)
        self.fused = group(ctx, BASE_TERMS + [EXTRA_TERM], "fused", pairs)
        self.extra = group(ctx, [EXTRA_TERM], "extra", pairs)
        self.rates = make_tool("sph.rates", ctx, k=2.0)
        # the same base group on the other loop, for --compare
        self.base_both = group(ctx, BASE_TERMS, "base_both", "both")
        self.base_once = group(ctx, BASE_TERMS, "base_once", "once")

    def run(self, tool) -> float:
        t0 = time.perf_counter()
        run_tool(tool, self.state)
        return time.perf_counter() - t0


def bench_size(n_target: int, repeat: int, seed: int = 0, pairs: str = "auto") -> dict:
    state, dx = jets_state(n_target, seed)
    ev = Evaluation(state, pairs)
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


def bench_compare(n_target: int, repeat: int, h_over_dx: float, precision: str,
                  threads: int, seed: int = 0) -> dict:
    """Old path (pairs = "both") and new path (pairs = "once"), interleaved per repeat."""
    numba.set_num_threads(threads)
    state, dx = jets_state(n_target, seed, h_over_dx, precision)
    ev = Evaluation(state)
    rng = np.random.default_rng(seed + 1)
    for _ in range(2):
        for tool in (ev.search, ev.base_both, ev.base_once, ev.rates):
            ev.run(tool)
    samples = {k: [] for k in ("search", "rates", "g_both", "g_once", "t_both", "t_once")}
    for _ in range(repeat):
        state.fields["r"] += 1e-3 * dx * rng.uniform(-1.0, 1.0, state.fields["r"].shape)
        t_search = ev.run(ev.search)
        t_both = ev.run(ev.base_both)
        t_once = ev.run(ev.base_once)
        t_rates = ev.run(ev.rates)
        for key, val in (("search", t_search), ("rates", t_rates), ("g_both", t_both),
                         ("g_once", t_once), ("t_both", t_search + t_both + t_rates),
                         ("t_once", t_search + t_once + t_rates)):
            samples[key].append(val)
    med = {k: statistics.median(v) for k, v in samples.items()}
    best = {k: min(v) for k, v in samples.items()}
    n = state.n
    return {
        "N": n, "h_over_dx": h_over_dx, "precision": precision, "threads": threads,
        "old_evals_per_s": n / med["t_both"], "old_best_evals_per_s": n / best["t_both"],
        "new_evals_per_s": n / med["t_once"], "new_best_evals_per_s": n / best["t_once"],
        "t_search_ms": 1e3 * med["search"], "t_rates_ms": 1e3 * med["rates"],
        "t_group_old_ms": 1e3 * med["g_both"], "t_group_new_ms": 1e3 * med["g_once"],
        "t_group_old_min_ms": 1e3 * best["g_both"], "t_group_new_min_ms": 1e3 * best["g_once"],
    }


def main_compare(args) -> int:
    print(f"pipesph rates benchmark, old path (pairs = both) vs new path (pairs = once): 2-D "
          f"jets lattice, wendland_quintic, numba {numba.__version__}, median (best) of "
          f"{args.repeat}")
    rows = []
    for n in args.sizes:
        for hdx in args.h_over_dx:
            for prec in args.precision:
                for nt in args.thread_counts:
                    t0 = time.perf_counter()
                    rows.append(bench_compare(n, args.repeat, hdx, prec, nt))
                    print(f"  N = {n}, h/dx = {hdx:g}, {prec}, {nt} thread(s): done in "
                          f"{time.perf_counter() - t0:.1f} s", file=sys.stderr)
    head = (f"{'N':>7} {'h/dx':>4} {'prec':>7} {'thr':>3} | {'old evals/s':>11} {'(best)':>8} "
            f"{'new evals/s':>11} {'(best)':>8} {'speed-up':>8} | {'group old':>9} "
            f"{'group new':>9} {'search':>7} {'rates':>6}")
    notes = ["evals/s = N / median time of search + group(4 terms) + rates (best: fastest one); "
             "speed-up of the medians; group/search/rates: median ms"]
    print_rows(notes, head, (
        f"{r['N']:>7} {r['h_over_dx']:>4g} {r['precision']:>7} {r['threads']:>3} | "
        f"{r['old_evals_per_s']:>11.3g} {r['old_best_evals_per_s']:>8.3g} "
        f"{r['new_evals_per_s']:>11.3g} {r['new_best_evals_per_s']:>8.3g} "
        f"{r['new_evals_per_s'] / r['old_evals_per_s']:>7.2f}x | "
        f"{r['t_group_old_ms']:>9.2f} {r['t_group_new_ms']:>9.2f} "
        f"{r['t_search_ms']:>7.2f} {r['t_rates_ms']:>6.3f}" for r in rows))
    write_csv(args.csv, rows)
    return 0


def print_rows(notes: list[str], head: str, lines) -> None:
    """A blank line, the notes, the header over a rule, then one line per row."""
    print()
    for note in notes:
        print(note)
    print(head)
    print("-" * len(head))
    for line in lines:
        print(line)


def write_csv(path: str | None, rows: list[dict]) -> None:
    """The rows (all with the same keys) as CSV at ``path``; nothing when None."""
    if path:
        with open(path, "w", newline="") as fh:
            writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
            writer.writeheader()
            writer.writerows(rows)
        print(f"wrote {path}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[10_000, 40_000, 160_000])
    ap.add_argument("--repeat", type=int, default=15, help="timed evaluations per size")
    ap.add_argument("--threads", type=int, default=None, help="numba threads (default: all)")
    ap.add_argument("--csv", default=None, help="also write the table to this CSV file")
    ap.add_argument("--pairs", default="auto", choices=("auto", "both", "once"),
                    help="loop of the interaction groups in the default table")
    ap.add_argument("--compare", action="store_true",
                    help="old path (pairs = both) vs new path (pairs = once) side by side")
    ap.add_argument("--h-over-dx", type=float, nargs="+", default=[H_OVER_DX],
                    help="--compare: smoothing lengths h/dx")
    ap.add_argument("--precision", nargs="+", default=["float64"],
                    choices=("float64", "float32"), help="--compare: precisions")
    ap.add_argument("--thread-counts", type=int, nargs="+", default=None,
                    help="--compare: numba thread counts (default: all)")
    args = ap.parse_args(argv)
    if args.threads:
        numba.set_num_threads(args.threads)
    if args.compare:
        args.thread_counts = args.thread_counts or [numba.get_num_threads()]
        return main_compare(args)

    print(f"pipesph rates benchmark: 2-D jets lattice, wendland_quintic, h/dx = {H_OVER_DX}, "
          f"float64, numba {numba.__version__}, threads = {numba.get_num_threads()} "
          f"(NUMBA_NUM_THREADS), median of {args.repeat}, pairs = {args.pairs}")
    rows = []
    for n in args.sizes:
        t0 = time.perf_counter()
        row = bench_size(n, args.repeat, pairs=args.pairs)
        rows.append(row)
        print(f"  N = {row['N']}: done in {time.perf_counter() - t0:.1f} s", file=sys.stderr)

    head = (f"{'N':>8} {'evals/s':>10} {'best':>9} {'total ms':>9} {'search':>8} {'group':>8} "
            f"{'rates':>7} | {'grp+fused':>9} {'grp+pass':>9} {'+term fused':>11} "
            f"{'+term pass':>10}")
    notes = ["one evaluation = search + group(4 terms) + rates;  times in ms (median); "
             "evals/s = N / median time of a whole evaluation, best = N / fastest one",
             "grp+fused: group with viscosity_morris fused in;  grp+pass: group, then morris as "
             "a second group"]
    print_rows(notes, head, (
        f"{r['N']:>8} {r['evals_per_s']:>10.3g} {r['best_evals_per_s']:>9.3g} "
        f"{r['t_total_ms']:>9.2f} "
        f"{r['t_search_ms']:>8.2f} {r['t_group_ms']:>8.2f} {r['t_rates_ms']:>7.3f} | "
        f"{r['t_group_fused_extra_ms']:>9.2f} {r['t_group_plus_pass_ms']:>9.2f} "
        f"{r['extra_fused_ms']:>11.2f} {r['extra_pass_ms']:>10.2f}" for r in rows))
    print()
    for r in rows:
        tot = r["t_search_ms"] + r["t_group_ms"] + r["t_rates_ms"]  # medians of the parts
        print(f"N = {r['N']}: split search {100 * r['t_search_ms'] / tot:.0f}% / group "
              f"{100 * r['t_group_ms'] / tot:.0f}% / rates {100 * r['t_rates_ms'] / tot:.0f}%; "
              f"extra term fused costs {r['extra_fused_ms']:.2f} ms, as a second pass "
              f"{r['extra_pass_ms']:.2f} ms")
    write_csv(args.csv, rows)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
