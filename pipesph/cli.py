"""The ``pipesph`` command: run, check, resume-free inspection of tools and plugins.

Exit status: 0 success; 2 invalid input (bad pipeline, bad ``--set``, bad plugin, a folder
holding another run or in use); 3 the simulation diverged (non-finite or unphysical state; last
good state saved); 4 stopped by SIGINT/SIGTERM (at the end of a step with a checkpoint, or
during start-up); 1 any other error; 141 stdout's reader went away (``| head``).
"""
from __future__ import annotations

import argparse
import os
import shlex
import signal
import sys
import traceback
import warnings

from .engine import interrupts  # the standard library only: cheap to import
from .engine.errors import PipelineError, PipesphError
from .execution.folders import folder_argument

EXIT_OK, EXIT_ERROR, EXIT_INPUT, EXIT_DIVERGED, EXIT_INTERRUPTED = 0, 1, 2, 3, 4
#: the reader of stdout went away (``pipesph tools | head``): as a Unix tool ended by SIGPIPE
EXIT_BROKEN_PIPE = 128 + 13


def _parser() -> argparse.ArgumentParser:
    from . import __version__

    p = argparse.ArgumentParser(prog="pipesph", description=__doc__.splitlines()[0])
    p.add_argument("--debug", action="store_true", help="show Python tracebacks")
    p.add_argument("--disable-plugin", action="append", default=[], metavar="NAME",
                   help="leave out an installed plugin (repeatable; also "
                        "PIPESPH_DISABLE_PLUGINS=a,b; `pipesph plugins` lists them)")
    p.add_argument("--version", action="version", version=f"pipesph {__version__}")
    sub = p.add_subparsers(dest="command", required=True)

    run = sub.add_parser("run", help="run a pipeline")
    run.add_argument("file", help="pipeline TOML file, or MODULE:PATH (pipesph:heun.toml)")
    run.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                     help="override a top-level parameter (repeatable)")
    run.add_argument("--with", action="append", default=[], dest="modifiers",
                     metavar="MODIFIER", help="add a modifier file after the bases (repeatable)")
    run.add_argument("--out", default=None, type=folder_argument,
                     help="output directory (default runs/<name>[+<modifier>][,NAME=VALUE...])")
    run.add_argument("--overwrite", action="store_true",
                     help="replace the outputs of another run in the output directory")
    run.add_argument("-q", "--quiet", action="count", default=0,
                     help="no progress bar, the one-line summary on stderr; -qq: no summary")
    run.add_argument("--profile", action="store_true", help="print time per tool at the end")
    run.add_argument("--debug", action="store_true", default=argparse.SUPPRESS, help=argparse.SUPPRESS)

    res = sub.add_parser("resume", help="finish a stopped, killed or diverged run (from its last "
                                        "checkpoint, or from the start)")
    res.add_argument("dir", help="the run's output directory")
    res.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                     help="change a parameter that does not alter what was computed so far "
                          "(t_end, steps, output and checkpoint schedules, max_energy_change, "
                          "rho_min, rho_max)")
    res.add_argument("-q", "--quiet", action="count", default=0,
                     help="no progress bar, the one-line summary on stderr; -qq: no summary")
    res.add_argument("--profile", action="store_true", help="print time per tool at the end")
    res.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                     help=argparse.SUPPRESS)

    chk = sub.add_parser("check", help="validate a pipeline without running it")
    chk.add_argument("file", help="pipeline TOML file, or MODULE:PATH")
    chk.add_argument("--set", action="append", default=[], metavar="NAME=VALUE")
    chk.add_argument("--with", action="append", default=[], dest="modifiers", metavar="MODIFIER",
                     help="add a modifier file (repeatable)")
    chk.add_argument("--show", action="store_true",
                     help="print the resolved tree with each tool's source file")
    chk.add_argument("--ranks", type=int, default=None, metavar="N",
                     help="check and show the pipeline as `mpiexec -n N` runs it (with the "
                          "parallel.* tools; needs no MPI)")
    chk.add_argument("--toml", action="store_true",
                     help="print the resolved pipeline as one self-contained TOML file")
    chk.add_argument("--debug", action="store_true", default=argparse.SUPPRESS, help=argparse.SUPPRESS)

    rep = sub.add_parser("report", help="figures (PNG) from run directories")
    rep.add_argument("dirs", nargs="+", help="run output directories")
    rep.add_argument("--out", default="report", type=folder_argument,
                     help="folder for the figures (default report)")
    rep.add_argument("--times", nargs="+", type=float, default=None, metavar="T",
                     help="snapshot times of the strips, in each case's time unit (t c0/L for "
                          "the jets, t U0/L for the Taylor-Green vortex); nearest snapshot "
                          "(default: four from the first to the last)")
    rep.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                     help=argparse.SUPPRESS)

    tools = sub.add_parser("tools", help="list tools, or describe one")
    tools.add_argument("name", nargs="?")
    tools.add_argument("--debug", action="store_true", default=argparse.SUPPRESS, help=argparse.SUPPRESS)

    swp = sub.add_parser("sweep", help="run a parameter sweep on Dask (see docs/sweeps.md)")
    from .sweep.cli import add_arguments as _sweep_arguments

    _sweep_arguments(swp)
    swp.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                     help=argparse.SUPPRESS)

    pipes = sub.add_parser("pipelines", help="list installed pipeline files, by package")
    pipes.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                       help=argparse.SUPPRESS)

    plugins = sub.add_parser("plugins", help="list installed plugins")
    plugins.add_argument("--debug", action="store_true", default=argparse.SUPPRESS, help=argparse.SUPPRESS)
    for action in p._subparsers._group_actions:
        for sub_parser in action.choices.values():
            sub_parser.add_argument("--disable-plugin", action="append",
                                    default=argparse.SUPPRESS, metavar="NAME",
                                    help=argparse.SUPPRESS)
    return p


def _one_line_warnings(message, category, filename, lineno, file=None, line=None):
    """pipesph's own warnings (plugins, run-time notices) as one line, without source."""
    text = str(message)
    if category.__module__.startswith("pipesph"):
        print(f"pipesph: warning: {text}", file=sys.stderr)
    else:
        print(warnings.formatwarning(message, category, filename, lineno, line),
              file=sys.stderr, end="")


def _install_interrupts(old: dict, watchdog: bool = True) -> None:
    """SIGINT/SIGTERM outside a run's time loop stop at once (exit status 4); the watchdog
    ends the process when the main thread cannot take the signal in time (numba compiling).
    ``old`` receives the previous handlers as each is replaced."""
    for sig in (signal.SIGINT, signal.SIGTERM):
        try:
            old[sig] = signal.signal(sig, interrupts.immediate_handler)
        except (ValueError, OSError):  # not the main thread
            pass
    if watchdog:
        interrupts.install_watchdog()


def main(argv: list[str] | None = None) -> int:
    """The command line; SIGINT/SIGTERM at any moment end it with exit status 4 (a run stops
    at the end of its step, start-up stops at once). Called with ``argv`` (in-process), the
    previous signal handlers are restored at the end; as the ``pipesph`` command, a signal
    arriving once the work is done is ignored, so the exit status stays the outcome's."""
    old: dict = {}
    shown = warnings.showwarning
    try:
        # a signal from here on ends in exit status 4; the watchdog (which may end the
        # process) only for the command itself, never inside a caller's process
        _install_interrupts(old, watchdog=argv is None)
        warnings.showwarning = _one_line_warnings
        with interrupts.unraisable_interrupts():
            return _main(argv)
    except KeyboardInterrupt as exc:  # while starting, or while reporting another outcome
        return _interrupted(exc)
    finally:
        warnings.showwarning = shown
        for sig, handler in old.items():
            signal.signal(sig, handler if argv is not None else signal.SIG_IGN)


def _main(argv: list[str] | None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        args = _parser().parse_args(argv)
    except KeyboardInterrupt as exc:
        return _interrupted(exc)
    args.argv = ["pipesph", *map(str, argv)]
    try:
        if args.disable_plugin:
            from .engine.registry import disable_plugins

            disable_plugins(args.disable_plugin)
        status = COMMANDS[args.command](args)
        interrupts.raise_swallowed()  # a signal Python dropped while the command ran
        return status
    except KeyboardInterrupt as exc:
        return _interrupted(exc)
    except PipesphError as exc:
        interrupt = interrupts.wrapped_interrupt(exc)  # a signal an error wraps: exit 4
        if interrupt is not None and exc.exit_status != EXIT_INTERRUPTED:  # (a RunInterrupted
            return _interrupted(interrupt)  # says where to resume: its message is kept below)
        if args.debug:
            traceback.print_exc()
        if not _speaks(exc):
            return _end_rank(exc, exc.exit_status)
        if exc.exit_status == EXIT_INTERRUPTED:
            print(f"pipesph: {_rank_prefix(exc)}{exc}", file=sys.stderr)
        else:
            print(f"pipesph: {_rank_prefix(exc)}error: {exc}", file=sys.stderr)
        return _end_rank(exc, exc.exit_status)
    except BrokenPipeError:
        return _reader_gone()
    except Exception as exc:  # noqa: BLE001
        interrupt = interrupts.wrapped_interrupt(exc)  # a signal an error wraps: exit 4
        if interrupt is not None:
            return _interrupted(interrupt)
        if args.debug:
            raise
        print(f"pipesph: {_rank_prefix(exc)}internal error: {type(exc).__name__}: {exc} (run "
              "with --debug for the traceback)", file=sys.stderr)
        return _end_rank(exc, EXIT_ERROR)


#: errors every rank of a distributed run raises together (checked collectively): rank 0
#: reports them and every rank exits with the same status; any other error is one rank's
#: alone, and ends the whole job (MPI_Abort) so that no rank waits for it
_COLLECTIVE = ("PipelineError", "PluginError", "SimulationDiverged", "InnerLoopDiverged",
               "RunInterrupted", "MpiSetupError")


def _job():
    """The MPI communicator of this process when it is one rank of a job of several."""
    if "pipesph.parallel.launch" not in sys.modules:
        return None
    comm = sys.modules["pipesph.parallel.launch"].current()
    return comm if comm is not None and comm.size > 1 else None


def _collective(exc) -> bool:
    return any(k.__name__ in _COLLECTIVE for k in type(exc).__mro__)


def _speaks(exc) -> bool:
    comm = _job()
    if comm is None:  # before MPI started (a file or --set refused on every rank alike):
        return not _collective(exc) or _launcher_rank() in (None, 0)  # rank 0 speaks
    return comm.is_root or not _collective(exc)


def _launcher_rank() -> int | None:
    from .parallel.launch import launcher_rank

    return launcher_rank()


def _rank_prefix(exc) -> str:
    comm = _job()
    return "" if comm is None or _collective(exc) else f"rank {comm.rank}: "


def _end_rank(exc, status: int) -> int:
    comm = _job()
    if comm is not None and not _collective(exc):
        sys.stderr.flush()
        comm.abort(status)
    return status


def _overrides(items: list[str]) -> dict:
    from .engine.loader import parse_override

    return dict(parse_override(text) for text in items)


def _warn(pipeline) -> None:
    for line in pipeline.document.get("warnings", []):
        print(f"pipesph: warning: {line}", file=sys.stderr)


def cmd_check(args) -> int:
    from .api import load

    pipeline = load(args.file, _overrides(args.set), modifiers=args.modifiers)
    _warn(pipeline)
    if args.ranks is not None:
        from .parallel.distribute import RanksOnly, distribute

        if args.ranks < 1:
            raise PipelineError(f"expected a rank count >= 1, got {args.ranks}", key="--ranks")
        pipeline.context.comm = RanksOnly(args.ranks)
        distribute(pipeline)
    if args.toml:
        import tomli_w

        from .engine.loader import resolved_document

        print(tomli_w.dumps(resolved_document(pipeline.document)))
        status = sys.stderr  # stdout holds the TOML file alone (pipesph check ... --toml > f)
    else:
        status = sys.stdout
    if args.show:
        from .show import pipeline_tree

        print(pipeline_tree(pipeline))
    n = sum(1 for _ in pipeline.walk()) - 1
    ranks = f", {args.ranks} ranks" if args.ranks else ""
    print(f"{args.file}: OK ({n} tools, dimension {pipeline.context.ndim}, "
          f"{pipeline.context.real.name}{ranks})", file=status)
    return EXIT_OK


def _reader_gone() -> int:
    """stdout's pipe closed: say nothing more (the interpreter's last flush would fail and
    print its own error: stdout now writes to the null device)."""
    try:
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    except (OSError, ValueError):  # no file descriptor (a caller's replaced stdout)
        pass
    return EXIT_BROKEN_PIPE


def _interrupted(exc: KeyboardInterrupt) -> int:
    name = f" by {exc.args[0]}" if exc.args else ""
    print(f"pipesph: interrupted{name}", file=sys.stderr)
    return EXIT_INTERRUPTED


def _notices(args):
    """One-line notices on stderr (numba compiling), unless -qq; above a progress bar."""
    if args.quiet >= 2:
        return None

    def notice(text):
        from tqdm import tqdm

        comm = _job()
        if comm is not None and not comm.is_root:  # rank 0 speaks for the job
            return

        tqdm.write(f"pipesph: {text}", file=sys.stderr)
        sys.stderr.flush()
    return notice


def _finish(result, args) -> int:
    """The summary: stdout by default, stderr with -q, none with -qq; exit status."""
    comm = _job()
    if comm is not None and not comm.is_root:  # rank 0 reports for the job
        return EXIT_INTERRUPTED if result.state.stop_requested else EXIT_OK
    if args.profile:
        print(result.profile_table())
    line = result.summary()
    if result.state.stop_requested:
        if not args.quiet:
            print(line)
        s = result.state.scalars
        saved = any(t.name == "output.checkpoint" for t in result.pipeline.walk())
        what = "checkpoint written" if saved else "no checkpoint (resume starts again)"
        print(f"pipesph: stopped by {result.state.stop_requested} after step {s.get('step', 0)} "
              f"(t = {s.get('t', 0.0):.6g} s, {result.steps} steps in this run); outputs "
              f"closed, {what}: continue with `pipesph resume {shlex.quote(str(result.out_dir))}`",
              file=sys.stderr)
        return EXIT_INTERRUPTED
    if not args.quiet:
        print(line)
    elif args.quiet == 1:
        print(f"pipesph: {line}", file=sys.stderr)
    return EXIT_OK


def cmd_run(args) -> int:
    from .api import run

    notices = _notices(args)
    with interrupts.compile_notice(notices or _silent):  # from the checks on
        result = run(args.file, _overrides(args.set), out_dir=args.out,
                     quiet=bool(args.quiet), modifiers=args.modifiers,
                     overwrite=args.overwrite, command=args.argv, notices=notices or _silent)
    return _finish(result, args)


def cmd_resume(args) -> int:
    from .api import resume

    notices = _notices(args)
    with interrupts.compile_notice(notices or _silent):
        result = resume(args.dir, _overrides(args.set), quiet=bool(args.quiet),
                        command=args.argv, notices=notices or _silent)
    return _finish(result, args)


def _silent(text: str) -> None:
    """The notice of -qq: nothing."""


def cmd_report(args) -> int:
    from .report import make_report

    for path in make_report(args.dirs, args.out, times=args.times):
        print(path)
    return EXIT_OK


def cmd_tools(args) -> int:
    from .docs import describe_tool, list_tools
    from .engine.registry import get_registry

    reg = get_registry()
    print(describe_tool(reg, args.name) if args.name else list_tools(reg))
    return EXIT_OK


def cmd_sweep(args) -> int:
    from .sweep.cli import main as sweep_main

    return sweep_main(args)


def cmd_pipelines(args) -> int:
    from .show import list_pipelines

    print(list_pipelines())
    return EXIT_OK


def cmd_plugins(args) -> int:
    from .engine.registry import DISABLE_ENV, get_registry

    reg = get_registry()
    counts: dict[str, int] = {}
    for plugin in reg.origin.values():
        counts[plugin] = counts.get(plugin, 0) + 1
    for name, version in reg.plugins:
        dist = reg.distributions.get(name, "").split(" ")[0]
        print(f"{name:16s} {version:10s} {dist:24s} {counts.get(name, 0)} registrations")
    for name, dist in reg.disabled:
        print(f"{name:16s} {'-':10s} {dist:24s} disabled (--disable-plugin / {DISABLE_ENV})")
    for name, why in reg.broken:
        print(f"{name:16s} {'-':10s} {'':24s} skipped: {why}")
    return EXIT_OK


COMMANDS = {"run": cmd_run, "resume": cmd_resume, "report": cmd_report, "check": cmd_check, "tools": cmd_tools, "plugins": cmd_plugins, "pipelines": cmd_pipelines,
            "sweep": cmd_sweep}


def keep_exit_status(status: int) -> int:
    """``status``, made the process's exit status under ``python -m``: CPython ends a ``-m``
    run by SIGINT, whatever it returns, once a KeyboardInterrupt was raised inside exec'd
    source text (a dataclass's generated methods while a signal arrives), even one handled
    (it keeps a flag for that); running source text once more clears the flag."""
    exec("pass")
    return status


if __name__ == "__main__":  # pragma: no cover
    sys.exit(keep_exit_status(main()))
