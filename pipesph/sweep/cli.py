"""The arguments and the command of ``pipesph sweep`` (see docs/sweeps.md).

:mod:`pipesph.cli` adds :func:`add_arguments` to its parser and calls :func:`main`; this
module imports nothing from it (run it as ``pipesph sweep`` or ``python -m pipesph.cli sweep``).
"""
from __future__ import annotations

import argparse

from ..execution.folders import folder_argument


def add_arguments(parser) -> None:
    """Add the sweep's arguments to its ``argparse`` sub-parser."""
    parser.description = ("Run every point of a sweep file (a base pipeline, fixed overrides "
                          "and axes of values) on dask.distributed, one folder per point, "
                          "results in DIR/sweep.nc. Rerunning skips finished points.")
    parser.add_argument("file", help="sweep TOML file (see docs/sweeps.md)")
    parser.add_argument("--out", default=None, metavar="DIR", type=folder_argument,
                        help="output folder (default: [sweep] out, else runs/sweeps/<name>)")
    parser.add_argument("--scheduler", default=None, metavar="ADDRESS",
                        help="run on an existing Dask cluster (tcp://host:port); default: a "
                             "LocalCluster of processes on this machine")
    parser.add_argument("--workers", type=_positive, default=None, metavar="N",
                        help="LocalCluster worker processes (default: cores, at most one per "
                             "point)")
    parser.add_argument("--threads", type=_positive, default=None, metavar="T",
                        help="numba threads per point (default: cores / workers)")
    parser.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                        help="add or change a fixed override of every point (repeatable)")
    parser.add_argument("--warm-up", action="store_true", default=None,
                        help="load every compiled kernel in each worker first, so the "
                             "points' wall times leave it out")
    parser.add_argument("--dry-run", action="store_true",
                        help="check every point and list them; run nothing")
    parser.add_argument("--quiet", action="store_true", help="no progress bar or messages")


def _positive(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
    return value


def main(args) -> int:
    """Run the sweep; returns the exit status (0: every point finished, ok or diverged;
    1: some point failed; 2: bad input, before anything ran, or started by an MPI
    launcher)."""
    from ..engine.loader import parse_override
    from ..parallel.launch import refuse_under_launcher
    from .spec import read_sweep

    refuse_under_launcher("sweep")

    overrides = dict(parse_override(text) for text in args.set)
    sweep = read_sweep(args.file, overrides)
    if args.dry_run:
        print(dry_run_listing(sweep, args.out))
        return 0
    from .execute import run_sweep

    outcome = run_sweep(args.file, args.out, scheduler=args.scheduler, workers=args.workers,
                        threads=args.threads, quiet=args.quiet, warm=args.warm_up, sweep=sweep)
    return outcome.exit_status


def dry_run_listing(sweep, out=None) -> str:
    """The points, one a line: name, state in the output folder (if any), what it sets."""
    from pathlib import Path

    from .execute import point_folder
    from .worker import read_status

    out_dir = Path(out) if out else sweep.default_out()
    shape = " x ".join(f"{d.name} {d.size}" for d in sweep.dims) or "1"
    lines = [f"{sweep.display}: {len(sweep.points)} points ({shape}), every one checked; "
             f"output folder {out_dir}"]
    fixed = ", ".join(f"{k} = {v!r}" for k, v in sweep.fixed.items())
    base = sweep.pipeline or "(an axis)"
    lines.append(f"  pipeline {base}" + (f", modifiers {', '.join(sweep.modifiers)}"
                                         if sweep.modifiers else "") +
                 (f"; fixed: {fixed}" if fixed else ""))
    points = ([sweep.reference] if sweep.reference else []) + list(sweep.points)
    width = max(len(p.name) for p in points)
    for p in points:
        rec = read_status(point_folder(out_dir, p))
        state = rec.get("status", "?") if rec else "-"
        sets = ", ".join(f"{k} = {v!r}" for k, v in p.values.items()) if not p.is_reference \
            else f"{p.pipeline}, " + ", ".join(f"{k} = {v!r}" for k, v in p.overrides.items())
        lines.append(f"  {p.name:{width}s}  {state:9s}  {sets}")
    return "\n".join(lines)
