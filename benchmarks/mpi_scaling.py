"""MPI runs against the serial one: equality, overhead, strong and weak scaling, and a model.

    python benchmarks/mpi_scaling.py equality   # jets nx 80 midpoint (Anderson 1e-8) 200 steps,
                                                # TGV Heun, dam break: 2 and 3 ranks vs serial
    taskset -c 0 python benchmarks/mpi_scaling.py overhead   # pipesph run vs mpiexec -n 1,
                                                # same core, neither bound by the launcher
    python benchmarks/mpi_scaling.py scaling    # 1 and 2 ranks: time per step, halo/migration
                                                # (Taylor-Green, Heun + analysis; --pipeline)
    python benchmarks/mpi_scaling.py network    # MPI ping-pong: latency and bandwidth here
    python benchmarks/mpi_scaling.py model [--us-per-eval X] [--latency S] [--bandwidth B]
                                                # time per step and efficiency at 64-1024 ranks

E_total diff* is over the largest |E_k| or |E_total(0)|. Every run is a subprocess (``pipesph run`` / ``mpiexec -n N pipesph run``) with one numba
thread per rank, so 2 ranks use the machine's 2 cores. The figures printed are what
docs/benchmarks.md ("MPI") quotes.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
MPIEXEC = shutil.which("mpiexec", path=str(BIN)) or shutil.which("mpiexec")
PIPESPH = str(BIN / "pipesph")


def _env(threads: int = 1):
    env = dict(os.environ, NUMBA_NUM_THREADS=str(threads))
    env.pop("PIPESPH_MPI", None)
    return env


def launch(ranks: int, out: Path, pipeline: str, sets: dict, threads: int = 1,
           profile: bool = False, bind: bool = True) -> tuple[float, str]:
    """Run on ``ranks`` processes (0: plain ``pipesph run``); (wall seconds of the run as
    run.json records it, stdout)."""
    args = [PIPESPH, "run", str(ROOT / pipeline), "--out", str(out), "--overwrite", "-qq"]
    for k, v in sets.items():
        args += ["--set", f"{k}={v}"]
    if profile:
        args.append("--profile")
    # each rank bound to its core by the launcher: unbound, 2 ranks took 1.5-1.8x as long
    # per step here (docs/benchmarks.md)
    binding = ["-bind-to", "core"] if bind else []
    cmd = args if ranks == 0 else [MPIEXEC, *binding, "-n", str(ranks), *args]
    proc = subprocess.run(cmd, capture_output=True, text=True, env=_env(threads), cwd=ROOT)
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed ({proc.returncode}): {proc.stderr[-2000:]}")
    summary = json.loads((out / "run.json").read_text())
    return float(summary["wall_s"]), proc.stdout


def compare(a: Path, b: Path) -> dict:
    """Worst relative difference of the particle fields, and whether the per-record rate
    evaluations (the midpoint's inner iterations) agree."""
    import xarray as xr

    worst, where = 0.0, ""
    with xr.open_dataset(a / "particles.nc") as x, xr.open_dataset(b / "particles.nc") as y:
        for name in x.data_vars:
            p, q = np.asarray(x[name], float), np.asarray(y[name], float)
            if not p.size:
                continue
            d = float(np.nanmax(np.abs(p - q)) / max(np.nanmax(np.abs(p)), 1e-300))
            if d > worst:
                worst, where = d, name
    with xr.open_dataset(a / "series.nc") as x, xr.open_dataset(b / "series.nc") as y:
        same_evals = bool(np.array_equal(x["n_evals"], y["n_evals"]))
        e_scale = max(float(np.nanmax(np.abs(np.asarray(x["E_k"])))),
                      abs(float(x["E_total"][0])))  # a dam break starts at rest
        d_energy = float(np.nanmax(np.abs(np.asarray(x["E_total"]) - np.asarray(y["E_total"]))))
        evals = int(np.asarray(x["n_evals"]).sum())
    return {"field": worst, "field_name": where, "same_evals": same_evals,
            "energy": d_energy / e_scale, "evals": evals}


CASES = {
    "jets midpoint (Anderson 1e-8)": ("pipelines/implicit_midpoint.toml",
                                       {"nx": 80, "steps": 200, "solver": "anderson",
                                        "tolerance": 1e-8, "iterations": 40}),
    "TGV Heun": ("pipelines/tgv_heun.toml", {"nx": 80, "steps": 200}),
    "dam break (walls, gravity, shifting)": ("pipelines/dam_break.toml",
                                             {"nx": 20, "steps": 200}),
}


def equality(args) -> None:
    tmp = Path(tempfile.mkdtemp(prefix="pipesph-mpi-"))
    print(f"{'case':40s} {'ranks':>5s} {'wall s':>8s} {'max field diff':>15s} "
          f"{'E_total diff*':>13s} {'same inner its':>15s}")
    for index, (label, (pipeline, sets)) in enumerate(CASES.items()):
        if args.case and args.case not in label:
            continue
        ref = tmp / f"{index}_serial"
        wall, _ = launch(0, ref, pipeline, sets)
        print(f"{label:40s} {'1':>5s} {wall:8.1f} {'(reference)':>15s}", flush=True)
        for ranks in (2, 3):
            out = tmp / f"{index}_{ranks}"
            wall, _ = launch(ranks, out, pipeline, sets)
            c = compare(ref, out)
            print(f"{label:40s} {ranks:5d} {wall:8.1f} {c['field']:15.2e} {c['energy']:13.2e} "
                  f"{str(c['same_evals']):>15s}  ({c['evals']} evaluations; worst "
                  f"{c['field_name']})", flush=True)


def _profile_shares(stdout: str) -> dict:
    """Shares [%] of the parallel tools in rank 0's --profile table."""
    shares = {"halo": 0.0, "migrate": 0.0, "total_s": 0.0, "halo_s": 0.0, "halo_calls": 0}
    for line in stdout.splitlines():
        m = re.match(r"^(\S+)\s+(\d+)\s+([\d.]+)\s+([\d.]+)%$", line.strip())
        if not m:
            continue
        tid, sec, share = m.group(1), float(m.group(3)), float(m.group(4))
        shares["total_s"] += sec
        if tid.endswith("_halo") or tid.endswith("_halo_select"):
            shares["halo"] += share
            shares["halo_s"] += sec
            shares["halo_calls"] += int(m.group(2))
        elif tid == "parallel_migrate":
            shares["migrate"] += share
    return shares


def overhead(args) -> None:
    tmp = Path(tempfile.mkdtemp(prefix="pipesph-mpi-"))
    pipeline, sets = "pipelines/heun.toml", {"nx": args.nx, "steps": args.steps}
    rows = {0: [], 1: []}
    for k in range(args.repeat):  # interleaved: a busy moment hits both
        for ranks in (0, 1):
            wall, _ = launch(ranks, tmp / f"o{ranks}_{k}", pipeline, sets, bind=False)
            rows[ranks].append(wall / args.steps)
    plain, one = min(rows[0]), min(rows[1])
    print(f"jets Heun nx {args.nx} ({args.nx ** 2} particles), {args.steps} steps, 1 thread, "
          f"best of {args.repeat}:")
    print(f"  pipesph run           {1e3 * plain:8.2f} ms/step")
    print(f"  mpiexec -n 1 ...      {1e3 * one:8.2f} ms/step   overhead {100 * (one / plain - 1):+.1f}%")


def scaling(args) -> None:
    tmp = Path(tempfile.mkdtemp(prefix="pipesph-mpi-"))
    print(f"{'run':34s} {'particles':>9s} {'ranks':>5s} {'ms/step':>8s} {'speed-up':>8s} "
          f"{'efficiency':>10s} {'halo %':>7s} {'migr %':>7s} {'halo rows':>9s} "
          f"{'us/call':>9s}")
    for kind, sizes in (("strong", [(args.nx, 1), (args.nx, 2)]),
                        ("weak", [(args.nx, 1), (int(round(args.nx * math.sqrt(2))), 2)])):
        base = None
        for nx, ranks in sizes:
            sets = {"nx": nx, "steps": args.steps}
            wall, out = launch(ranks, tmp / f"{kind}{nx}_{ranks}", args.pipeline, sets,
                               profile=True)
            per = wall / args.steps
            sh = _profile_shares(out)
            if base is None:
                base = per
            speed = base / per if kind == "strong" else float("nan")
            eff = speed / ranks if kind == "strong" else base / per
            name = f"{kind} {Path(args.pipeline).stem} nx {nx}"
            rows = _mean_halo_rows(tmp / f"{kind}{nx}_{ranks}") / max(ranks, 1)
            per_call = 1e6 * sh["halo_s"] / max(sh["halo_calls"], 1)
            print(f"{name:34s} {nx * nx:9d} {ranks:5d} "
                  f"{1e3 * per:8.2f} {speed:8.2f} {eff:10.2f} {sh['halo']:7.1f} "
                  f"{sh['migrate']:7.1f} {rows:9.0f} {per_call:9.0f}", flush=True)


def _mean_halo_rows(out: Path) -> float:
    """Mean of ``halo_rows`` (all ranks together) over the run; 0 for a serial run."""
    import xarray as xr

    with xr.open_dataset(out / "series.nc") as ds:
        return float(ds["halo_rows"][1:].mean()) if "halo_rows" in ds else 0.0


PINGPONG = r"""
import time, numpy as np
from mpi4py import MPI
c = MPI.COMM_WORLD
out = []
for size in (8, 80_000, 8_000_000):
    buf = np.zeros(size // 8)
    reps = 2000 if size < 1000 else (200 if size < 1e6 else 20)
    c.Barrier(); t = time.perf_counter()
    for _ in range(reps):
        if c.rank == 0: c.Send(buf, 1); c.Recv(buf, 1)
        else: c.Recv(buf, 0); c.Send(buf, 0)
    out.append((size, (time.perf_counter() - t) / (2 * reps)))
c.Barrier(); t = time.perf_counter()
for _ in range(2000): c.allgather(1.0)
red = (time.perf_counter() - t) / 2000
if c.rank == 0:
    for size, dt in out: print(f"PP {size} {dt}")
    print(f"RED {red}")
"""


def network(args) -> dict:
    proc = subprocess.run([MPIEXEC, "-n", "2", sys.executable, "-c", PINGPONG],
                          capture_output=True, text=True, env=_env())
    if proc.returncode:
        raise SystemExit(proc.stderr)
    pp = {int(ln.split()[1]): float(ln.split()[2]) for ln in proc.stdout.splitlines()
          if ln.startswith("PP")}
    red = float(next(ln.split()[1] for ln in proc.stdout.splitlines() if ln.startswith("RED")))
    latency = pp[8]
    bandwidth = 8_000_000 / (pp[8_000_000] - latency)
    print(f"shared memory, 2 ranks: latency {1e6 * latency:.1f} us, bandwidth "
          f"{bandwidth / 1e9:.2f} GB/s, allgather of one float {1e6 * red:.1f} us")
    return {"latency": latency, "bandwidth": bandwidth, "reduction": red}


def model(args) -> None:
    """Time per step of one rank holding n = N/P particles in a cube of an RCB (3-D):

    - compute: ``evals`` rate evaluations on the owned rows and, as this version does, on
      the halo rows too (``halo/n`` extra), at ``us_per_eval`` per particle-evaluation
      (docs/three_d.md: 12 us per particle-step of 3 evaluations at h/dx 1.5, one core);
      "owned only" is the same with the halo rows' own sums skipped (the next step);
    - halo: per evaluation one selection (positions, 3 doubles per row) and one exchange
      per group (``fields`` doubles per row), to the face/edge/corner neighbours (<= 26
      messages of latency ``latency``) plus the O(P) scan of an Alltoallv, at ``bandwidth``;
    - reductions: ``reductions`` allgathers per step (the midpoint's residual and Anderson
      Gram sums per inner iteration, energies, balance, stop agreement), each
      latency x log2(P) + 8 B x P x k / bandwidth;
    - limits this version has: every rank builds the whole case (N x 400 B at the start),
      rank 0 gathers every snapshot (N x 10 x 8 B).
    """
    k = args.support_dx
    evals = args.evals
    print(f"assumptions: {args.us_per_eval:.3g} us per particle-evaluation, {evals} rate "
          f"evaluations per step, halo {k:g} dx deep, {args.fields} doubles per halo row per "
          f"group exchange (+3 for the selection), {args.exchanges} groups per evaluation; "
          f"latency {1e6 * args.latency:.1f} us, bandwidth {args.bandwidth / 1e9:.1f} GB/s "
          f"per rank, {args.reductions} reductions per step of <= 32 doubles; software "
          f"{1e6 * args.call_overhead:.0f} us per halo call + {1e9 * args.row_cost:.0f} ns "
          f"per halo row and call")
    print(f"{'N':>8s} {'P':>5s} {'n/rank':>9s} {'halo/n':>7s} {'compute s':>10s} "
          f"{'halo s':>8s} {'reduce s':>9s} {'s/step':>8s} {'eff.':>5s} "
          f"{'eff. owned only':>15s} {'case GB/rank':>12s} {'snapshot GB':>11s}")
    for n_total in (1e7, 1e8, 1e9):
        for p in (64, 128, 256, 512, 1024):
            n = n_total / p
            side = n ** (1.0 / 3.0)
            halo = (side + 2 * k) ** 3 - side ** 3  # rows within the support of the cube
            ideal = evals * n * args.us_per_eval * 1e-6
            compute = ideal * (n + halo) / n
            owned_only = ideal * (n + 0.5 * halo) / n  # owned-halo pairs still visited once
            messages = min(26, p - 1)
            per_eval = ((args.exchanges + 1) * (messages * args.latency + p * 0.1e-6
                                                + args.call_overhead)
                        + halo * (args.exchanges * args.fields + 3) * 8 / args.bandwidth
                        + halo * (args.exchanges + 1) * args.row_cost)
            halo_s = evals * per_eval
            reduce_s = args.reductions * (args.latency * math.log2(p)
                                          + 8 * 32 * p / args.bandwidth)
            total = compute + halo_s + reduce_s
            total_owned = owned_only + halo_s + reduce_s
            print(f"{n_total:8.0e} {p:5d} {n:9.3g} {halo / n:7.3f} {compute:10.3g} "
                  f"{halo_s:8.3g} {reduce_s:9.3g} {total:8.3g} {ideal / total:5.2f} "
                  f"{ideal / total_owned:15.2f} {n_total * 400 / 1e9:12.3g} "
                  f"{n_total * 80 / 1e9:11.3g}")


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("what", choices=("equality", "overhead", "scaling", "network", "model"))
    parser.add_argument("--case", default="", help="equality: only cases whose label has this")
    parser.add_argument("--nx", type=int, default=160, help="overhead/scaling: nx")
    parser.add_argument("--pipeline", default="pipelines/tgv_heun.toml",
                        help="scaling: the pipeline (a connected flow: the jets need no halo "
                             "before they meet)")
    parser.add_argument("--steps", type=int, default=60)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--us-per-eval", type=float, default=4.0,
                        help="model: us per particle and rate evaluation (3-D, one core)")
    parser.add_argument("--support-dx", type=float, default=3.0,
                        help="model: kernel support in dx (h/dx 1.5 with Wendland: 3)")
    parser.add_argument("--evals", type=int, default=7,
                        help="model: rate evaluations per step (midpoint Anderson: 6.4 + 1)")
    parser.add_argument("--fields", type=int, default=6, help="model: doubles per halo row "
                        "and group (m, rho, p, u)")
    parser.add_argument("--exchanges", type=int, default=1, help="model: groups per evaluation")
    parser.add_argument("--reductions", type=int, default=20, help="model: per step")
    parser.add_argument("--call-overhead", type=float, default=0.0,
                        help="model: seconds of software per halo call (measured by scaling)")
    parser.add_argument("--row-cost", type=float, default=0.0,
                        help="model: seconds per halo row and call: selection, packing, the "
                             "combined-set copies (measured by scaling)")
    parser.add_argument("--latency", type=float, default=2e-6, help="model: seconds")
    parser.add_argument("--bandwidth", type=float, default=10e9, help="model: bytes/s")
    args = parser.parse_args(argv)
    if MPIEXEC is None and args.what != "model":
        raise SystemExit("no mpiexec: pip install pipesph[mpi]")
    start = time.perf_counter()
    {"equality": equality, "overhead": overhead, "scaling": scaling, "network": network,
     "model": model}[args.what](args)
    print(f"({time.perf_counter() - start:.0f} s)")


if __name__ == "__main__":
    main()
