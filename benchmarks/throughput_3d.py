"""Throughput in 3-D beside 2-D at the same particle count, and where the time goes.

Each size runs the 3-D Taylor-Green vortex (``pipelines/cases/tgv_3d.toml`` with Heun, the
energy analysis on, h = 1.5 dx, a cubic lattice of nx^3 particles; without the shifting that
``pipelines/tgv_3d.toml`` adds) and the 2-D one
(``pipelines/tgv_heun.toml`` with nx = sqrt(N) and the same h/dx) for a few steps, after a
warm-up run that fills the numba caches, and prints per run:

* ``evals/s``: particle-evaluations per second, N x (rate evaluations of the scheme and of
  the analysis) / the time loop's seconds;
* ``us/p-step``: microseconds per particle and time step (the whole step: scheme, analysis,
  writers);
* ``ns/pair``: nanoseconds per neighbour pair and evaluation in the fused pair loop (each
  unordered pair of the initial lattice closer than the support 2h, visited once);
* ``B/particle``: bytes per particle of the state's fields and the cell list;
* the shares of the time loop: ``search`` (cell list), ``pairs`` (the fused loops),
  ``scheme`` (the scheme's pointwise tools: EOS, rates, predictor, increments, update),
  ``analysis`` (its pointwise tools: extension to t*, balance, energies; its search and
  pair loop are in the two columns before), ``output`` (series, snapshots, checkpoints),
  ``other`` (checks, clock, diagnostics).

    python benchmarks/throughput_3d.py                          # N = 10k .. 160k
    python benchmarks/throughput_3d.py --sizes 10000 40000 --steps 5 --csv out.csv
    NUMBA_NUM_THREADS=2 python benchmarks/throughput_3d.py --sizes 40000
    python benchmarks/throughput_3d.py --extruded    # tgv_extruded.toml against 2-D (L1)

Timings come from the executor's per-tool clock (what ``pipesph run --profile`` prints),
over the time loop only: the case set-up and the initial evaluation are left out.
"""
from __future__ import annotations

import argparse
import csv
import sys
import tempfile
import time
from pathlib import Path

import numba
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
PIPELINES = ROOT / "pipelines"
CATEGORIES = ("search", "pairs", "scheme", "analysis", "output", "other")
OUTPUT_TOOLS = ("series", "snapshots", "checkpoint")


def category(tool_id: str) -> str:
    """The share of the time loop a profiled tool id (``time.integrate.eval_n.sums``) goes to."""
    last = tool_id.rsplit(".", 1)[-1]
    if last == "neighbours":
        return "search"
    if last == "sums":
        return "pairs"
    if last in OUTPUT_TOOLS:
        return "output"
    if tool_id.startswith(("time.analysis.", "time.energies")):
        return "analysis"
    if tool_id.startswith(("time.integrate.", "time.pressure_end")):
        return "scheme"
    return "other"


def lattice_neighbours(ndim: int, h_over_dx: float, support: float = 2.0) -> int:
    """Neighbours of a particle of the cubic lattice closer than support * h (itself not
    counted): what a lattice start gives every particle."""
    radius = support * h_over_dx
    k = int(np.ceil(radius))
    axis = np.arange(-k, k + 1)
    grids = np.meshgrid(*([axis] * ndim), indexing="ij")
    d2 = sum(g.astype(float) ** 2 for g in grids)
    return int(np.count_nonzero((d2 < radius * radius) & (d2 > 0)))


def state_bytes(state) -> int:
    """Bytes held per run by the state's fields and array resources (the cell list)."""
    total = sum(a.nbytes for a in state.fields.values() if isinstance(a, np.ndarray))
    for res in state.resources.values():
        for value in getattr(res, "__dict__", {}).values():
            if isinstance(value, np.ndarray):
                total += value.nbytes
    return total


def measure(pipeline: Path, overrides: dict, ndim: int, h_over_dx: float) -> dict:
    from pipesph.api import read_summary, run

    out = Path(tempfile.mkdtemp(prefix="pipesph-tp3d-"))
    start = time.perf_counter()
    res = run(pipeline, overrides, out_dir=out, quiet=True)
    wall = time.perf_counter() - start
    summary = read_summary(out) or {}
    n, steps = res.state.n, res.steps
    evals = int(summary.get("n_evals", 0)) + int(summary.get("n_evals_analysis", 0))
    shares = dict.fromkeys(CATEGORIES, 0.0)
    loop_evals = 0
    for tool_id, calls, seconds in res.executor.profile():
        if tool_id.startswith("time."):
            shares[category(tool_id)] += seconds
            if tool_id.endswith(".sums"):
                loop_evals += calls
    loop = sum(shares.values())
    nb = lattice_neighbours(ndim, h_over_dx)
    pairs = n * nb / 2
    return {"ndim": ndim, "N": n, "steps": steps, "evals": evals, "neighbours": nb,
            "loop_s": loop, "wall_s": wall,
            "evals_per_s": n * evals / loop,
            "us_per_particle_step": 1e6 * loop / (n * steps),
            "ns_per_pair": 1e9 * shares["pairs"] / (pairs * loop_evals),
            "bytes_per_particle": state_bytes(res.state) / n,
            **{f"{k}_share": v / loop for k, v in shares.items()}}


def cases(n_target: int, steps: int, h_over_dx: float):
    """(pipeline, overrides, ndim) of the 3-D and the 2-D run of about n_target particles."""
    quiet = {"steps": steps, "t_end": 1e9, "output_every": 10**6, "checkpoint_every": 10**6,
             "checkpoint_seconds": 1e9, "h_over_dx": h_over_dx}
    n3 = max(8, round(n_target ** (1 / 3)))
    n2 = max(8, round(n_target ** 0.5))
    return [(plain_tgv_3d(), {**quiet, "nx": n3}, 3),
            (PIPELINES / "tgv_heun.toml", {**quiet, "nx": n2}, 2)]


def plain_tgv_3d() -> Path:
    """The 3-D vortex with Heun and nothing else (tgv_3d.toml adds particle shifting, which
    the 2-D tgv_heun.toml has not): the same physics and scheme in both dimensions."""
    path = Path(tempfile.gettempdir()) / "pipesph_throughput_tgv_3d_heun.toml"
    path.write_text("[pipeline]\nname = \"tgv_3d_heun\"\nextend = [\"pipesph:cases/tgv_3d.toml\", "
                    "\"pipesph:schemes/heun.toml\"]\n")
    return path


def extruded_against_2d(overrides: dict) -> list[dict]:
    """The extruded vortex (pipelines/tgv_extruded.toml) and the 2-D one at the same nx and
    h/dx to the same t_end: L1 velocity error against the analytic decay (the measures of
    benchmarks/_tgv_metric.py, over x, y, u, v), and what is left of z in the 3-D run; then
    the 2-D run with the kernel the extruded lattice sums the 3-D one to
    (pipesph/physics/extruded_kernel.py; at its h/dx = 1.9 only): the 3-D run is that run
    but for the Morris viscosity's eta2 regularisation, so their L1 differ by that alone,
    and the 2-D runs' by the kernel's shape."""
    import xarray as xr

    sys.path.insert(0, str(ROOT / "benchmarks"))
    from _tgv_metric import pipesph_final

    from pipesph.api import run
    from pipesph.engine.loader import load_document
    from pipesph.engine.pipeline_parameters import parameter_values
    from pipesph.physics import extruded_kernel
    from pipesph.testing import use_plugin

    values = parameter_values(load_document(PIPELINES / "tgv_extruded.toml", overrides))
    same = {k: values[k] for k in ("nx", "h_over_dx", "t_end")}
    runs = [("3-D extruded", "tgv_extruded.toml", overrides), ("2-D", "tgv_heun.toml", same)]
    if abs(float(same["h_over_dx"]) * extruded_kernel.DZ_OVER_H - 1.0) < 1e-12:
        runs.append(("2-D, projected kernel", "tgv_heun.toml",
                     {**same, "kernel": extruded_kernel.WENDLAND_QUINTIC_EXTRUDED.name}))
    else:
        print("the projected kernel is for h/dx = 1.9: its 2-D row left out")
    rows = []
    for name, pipeline, sets in runs:
        out = Path(tempfile.mkdtemp(prefix="pipesph-ext-"))
        start = time.perf_counter()
        with use_plugin(extruded_kernel, name="extruded_kernel"):
            res = run(PIPELINES / pipeline, sets, out_dir=out, quiet=True)
        row = {"run": name, "N": res.state.n, "wall_s": time.perf_counter() - start,
               **pipesph_final(str(out))}
        if name.startswith("3-D"):
            with xr.open_dataset(out / "particles.nc") as ds:
                nz = int(values["nz"])
                nx = int(same["nx"])
                w = float(np.abs(ds["w"].values).max())
                spread = max(float(np.abs(a - a[..., :1]).max()) for a in (
                    ds[k].values.reshape(ds.sizes["time"], nx, nx, nz) for k in ("u", "v")))
            row.update(max_w=w, z_spread_uv=spread)
        rows.append(row)
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[10_000, 20_000, 40_000, 80_000,
                                                             160_000])
    ap.add_argument("--steps", type=int, default=5, help="time steps per run (Heun + analysis)")
    ap.add_argument("--h-over-dx", type=float, default=1.5, help="h/dx of both runs")
    ap.add_argument("--csv", help="also write the rows to this CSV file")
    ap.add_argument("--extruded", action="store_true",
                    help="instead: the extruded Taylor-Green vortex against the 2-D run (L1)")
    ap.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                    help="with --extruded: overrides of pipelines/tgv_extruded.toml")
    args = ap.parse_args(argv)
    if args.extruded:
        from pipesph.engine.pipeline_parameters import parse_override

        rows = extruded_against_2d(dict(parse_override(item) for item in args.set))
        for row in rows:
            print(", ".join(f"{k} = {v:.4g}" if isinstance(v, float) else f"{k} = {v}"
                            for k, v in row.items()))
        print(f"L1 3-D / L1 2-D = {rows[0]['L1'] / rows[1]['L1']:.4f}")
        if len(rows) > 2:
            print(f"L1 3-D / L1 2-D with the projected kernel = "
                  f"{rows[0]['L1'] / rows[2]['L1']:.4f}")
        return 0
    for pipeline, overrides, _ in cases(8**3, 1, args.h_over_dx):  # warm-up: compile once
        from pipesph.api import run

        run(pipeline, {**overrides, "nx": 12}, out_dir=tempfile.mkdtemp(), quiet=True)
    print(f"numba threads: {numba.get_num_threads()}; Heun + energy analysis "
          f"(3 evaluations per step), h/dx = {args.h_over_dx:g}, {args.steps} steps per run")
    head = (f"{'d':>2s} {'N':>8s} {'nb':>4s} {'evals/s':>10s} {'us/p-step':>10s} "
            f"{'ns/pair':>8s} {'B/part':>7s} " + " ".join(f"{c:>8s}" for c in CATEGORIES))
    print(head)
    rows = []
    for size in args.sizes:
        for pipeline, overrides, ndim in cases(size, args.steps, args.h_over_dx):
            row = measure(pipeline, overrides, ndim, args.h_over_dx)
            rows.append(row)
            print(f"{ndim:2d} {row['N']:8d} {row['neighbours']:4d} {row['evals_per_s']:10.3g} "
                  f"{row['us_per_particle_step']:10.3g} {row['ns_per_pair']:8.3g} "
                  f"{row['bytes_per_particle']:7.0f} "
                  + " ".join(f"{100 * row[c + '_share']:7.1f}%" for c in CATEGORIES),
                  flush=True)
    if args.csv:
        with open(args.csv, "w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=list(rows[0]))
            writer.writeheader()
            writer.writerows(rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
