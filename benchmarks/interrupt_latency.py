#!/usr/bin/env python
"""How fast Ctrl-C stops a run with empty caches (every new user's first run).

For each delay, ``--tries`` runs of ``pipesph run PIPELINE`` with a fresh NUMBA_CACHE_DIR and
PIPESPH_CACHE_DIR get SIGINT that many seconds after start (imports, checks, numba
compiling); prints per delay the exit statuses, the slowest and median time from the
signal to the process's end, and whether any run printed a traceback. Also the warm start:
the time from launch to the end of a one-step run with warm caches, less the step.

    python benchmarks/interrupt_latency.py --tries 10 --delays 0.5 1.5 3 6
"""
from __future__ import annotations

import argparse
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def interrupt_once(pipeline: str, delay: float) -> tuple[int, float, bool]:
    with tempfile.TemporaryDirectory() as tmp:
        env = dict(os.environ, NUMBA_CACHE_DIR=f"{tmp}/numba", PIPESPH_CACHE_DIR=f"{tmp}/pipesph")
        proc = subprocess.Popen([sys.executable, "-m", "pipesph.cli", "run", pipeline, "--out",
                                 f"{tmp}/run", "-q"], env=env, cwd=ROOT,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        time.sleep(delay)
        sent = time.monotonic()
        proc.send_signal(signal.SIGINT)
        _out, err = proc.communicate(timeout=120)
        return proc.returncode, time.monotonic() - sent, "Traceback" in err


def warm_start(pipeline: str) -> float:
    """Seconds from launch to the first step's start, warm caches (wall less the run's own
    time of its one step as run.json records it)."""
    import json

    with tempfile.TemporaryDirectory() as tmp:
        args = [sys.executable, "-m", "pipesph.cli", "run", pipeline, "--set", "steps=1", "-qq"]
        subprocess.run(args + ["--out", f"{tmp}/warmup"], cwd=ROOT, check=True)
        began = time.monotonic()
        subprocess.run(args + ["--out", f"{tmp}/run"], cwd=ROOT, check=True)
        total = time.monotonic() - began
        step = json.loads(Path(f"{tmp}/run/run.json").read_text())["wall_s"]
        return total - step


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--pipeline", default=str(ROOT / "pipelines" / "implicit_midpoint.toml"))
    p.add_argument("--tries", type=int, default=3)
    p.add_argument("--delays", type=float, nargs="+", default=[0.5, 1.5, 3.0, 6.0])
    args = p.parse_args()
    print(f"{'delay s':>8} {'tries':>5} {'exit codes':>12} {'median s':>9} {'max s':>7} "
          f"{'traceback':>9}")
    for delay in args.delays:
        rows = [interrupt_once(args.pipeline, delay) for _ in range(args.tries)]
        codes = sorted({r[0] for r in rows})
        took = [r[1] for r in rows]
        print(f"{delay:8.1f} {len(rows):5d} {','.join(map(str, codes)):>12} "
              f"{statistics.median(took):9.2f} {max(took):7.2f} {any(r[2] for r in rows)!s:>9}")
    print(f"warm start to the first step: {warm_start(args.pipeline):.2f} s")


if __name__ == "__main__":
    main()
