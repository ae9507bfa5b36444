"""What the pipesph-against-PySPH benchmarks share: their options, the two subprocesses, and
which of them an invocation runs.

Both codes run one after the other in one invocation, on the same number of threads
(OMP_NUM_THREADS, NUMBA_NUM_THREADS): absolute times move 20-30% between invocations here.
Without a PySPH interpreter (``--pysph-python`` or PIPESPH_PYSPH_PYTHON) the PySPH run is
skipped with a message and the pipesph run still reported. ``wall s`` is each subprocess from
start to exit (set-up, compilation from the codes' caches, the run, outputs); ``solver s``
each code's own figure: pipesph's run time (run.json), PySPH's "Run took".
"""
from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

SKIPPED = ("PySPH skipped: no interpreter (give --pysph-python or set PIPESPH_PYSPH_PYTHON; "
           "see docs/pysph_comparison.md)")


def add_options(p: argparse.ArgumentParser) -> None:
    """The options every side-by-side benchmark takes."""
    p.add_argument("--pysph-python", default=os.environ.get("PIPESPH_PYSPH_PYTHON"))
    p.add_argument("--pysph-home", default=os.environ.get("PIPESPH_PYSPH_HOME"),
                   help="HOME for PySPH (its compile cache lives in $HOME/.pysph; default: "
                        "$PIPESPH_PYSPH_HOME, else VENV/../home if that exists)")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--keep", type=Path, default=None, help="keep the outputs under this folder")
    p.add_argument("--pipesph-set", action="append", default=[], metavar="NAME=VALUE",
                   help="one more --set for the pipesph run (e.g. analysis=false: no energy "
                        "analysis, as PySPH computes none)")
    p.add_argument("--only", choices=("pipesph", "pysph"), default=None,
                   help="run one code only (the times of two invocations are not comparable)")


def pysph_skipped(a) -> str | None:
    """Why the PySPH runs are skipped (no interpreter given, or none at that path), else None;
    without ``--pysph-home`` takes VENV/../home when the interpreter is VENV/bin/python and
    that folder exists (where ``install_pysph.sh`` keeps PySPH's compile cache)."""
    if not a.pysph_python:
        return SKIPPED
    if not Path(a.pysph_python).exists():
        return f"PySPH skipped: {a.pysph_python} does not exist"
    if a.pysph_home is None:
        home = Path(a.pysph_python).absolute().parent.parent.parent / "home"
        if home.is_dir():
            a.pysph_home = str(home)
    return None


def run_both(a, run_pipesph, run_pysph, prefix: str) -> list[dict]:
    """The rows of the codes this invocation runs: pipesph (``run_pipesph(a, out)``) first,
    then PySPH (``run_pysph(a, out, tmp)``) where an interpreter is given, else a message."""
    tmp = Path(tempfile.mkdtemp(prefix=prefix))
    base = a.keep or tmp
    rows = [] if a.only == "pysph" else [run_pipesph(a, base / "pipesph")]
    if a.only == "pipesph":
        return rows
    why = pysph_skipped(a)
    if why is None:
        rows.append(run_pysph(a, base / "pysph", tmp))
    else:
        print(why)
    return rows


def pipesph_run(a, pipeline: str, out: Path, sets: list[str]) -> tuple[dict, dict | None]:
    """Run ``pipesph run PIPELINE`` with ``sets`` and the user's ``--pipesph-set`` items on
    ``a.threads`` threads: (row with code, cmd, wall and on failure error; run.json or None)."""
    exe = Path(sys.executable).with_name("pipesph")
    cmd = [str(exe), "run", pipeline, "--out", str(out), "--overwrite", "-qq"]
    for item in [*sets, *a.pipesph_set]:
        cmd += ["--set", item]
    env = {**os.environ, "NUMBA_NUM_THREADS": str(a.threads)}
    start = time.time()
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env)
    row = {"code": "pipesph", "cmd": " ".join(cmd), "wall": time.time() - start}
    if proc.returncode != 0:
        row["error"] = f"exit {proc.returncode}: {(proc.stderr or proc.stdout).strip()[-200:]}"
        return row, None
    summary = json.loads((out / "run.json").read_text())
    row["solver"] = summary.get("wall_s")
    row["particles"] = summary.get("particles")
    return row, summary


def pysph_run(a, script: str, script_args: list[str], pysph_args: list[str], tmp: Path
              ) -> tuple[dict, dict | None]:
    """Run a PySPH child ``script`` (it prints one line ``PYSPH_CHILD <json>``) with
    ``script_args`` then the example's ``pysph_args`` on ``a.threads`` OpenMP threads:
    (row with code, cmd, wall, solver or error; the child's json or None)."""
    cmd = [a.pysph_python, "-c", script, *script_args, *pysph_args, "--openmp"]
    env = {**os.environ, "OMP_NUM_THREADS": str(a.threads), "MPLCONFIGDIR": str(tmp / "mpl")}
    if a.pysph_home:
        env["HOME"] = a.pysph_home
    start = time.time()
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env)
    row = {"code": "pysph", "cmd": " ".join(cmd[:2] + ["'<script>'"] + cmd[3:]),
           "wall": time.time() - start}
    child = [ln for ln in proc.stdout.splitlines() if ln.startswith("PYSPH_CHILD ")]
    if proc.returncode != 0 or not child:
        row["error"] = f"exit {proc.returncode}: {(proc.stderr or proc.stdout).strip()[-200:]}"
        return row, None
    info = json.loads(child[-1].split(" ", 1)[1])
    took = re.findall(r"Run took:\s*([0-9.]+)", proc.stdout + proc.stderr)
    row["solver"] = float(took[-1]) if took else info["end"] - info["start"]
    return row, info
