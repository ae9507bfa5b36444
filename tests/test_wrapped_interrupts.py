"""A signal that Python hands on wrapped in another exception still ends a command as a
signal (exit status 4), and ``python -m pipesph.cli`` keeps that status.

Found by signalling start-up at random moments (1 in 12 runs of
``test_ctrl_c_with_empty_caches_stops_within_two_seconds[0.5]``): a SIGINT during the import
of a tool module surfaced as the plugin's RuntimeError (exit 2), or, raised in a dataclass's
generated code, made CPython end the ``-m`` process by SIGINT after main returned 4. These
tests make both cases happen on purpose instead of by timing.
"""
from __future__ import annotations

import json
import subprocess
import sys

import pluggy
import pytest
from conftest import PIPELINES

import pipesph
from pipesph import cli
from pipesph.engine import hookspecs, registry
from pipesph.engine.interrupts import wrapped_interrupt


class _InterruptedDescriptor:
    def __set_name__(self, owner, name):
        raise KeyboardInterrupt("SIGINT")


def _class_creation_interrupted():
    """What a signal during a tool module's import looks like: Python 3.11 wraps the
    KeyboardInterrupt from __set_name__ in a RuntimeError (3.12 lets it through)."""
    class Tool:  # noqa: F841 - created for its side effect
        param = _InterruptedDescriptor()


def test_the_interrupt_behind_a_wrapping_exception_is_found():
    with pytest.raises((RuntimeError, KeyboardInterrupt)) as info:
        _class_creation_interrupted()
    found = wrapped_interrupt(info.value)
    assert isinstance(found, KeyboardInterrupt) and found.args == ("SIGINT",)
    assert wrapped_interrupt(ValueError("plain")) is None
    chained = RuntimeError("outer")
    chained.__cause__ = ValueError("inner")
    assert wrapped_interrupt(chained) is None


def test_a_plugin_hook_interrupted_by_a_signal_raises_the_signal_not_a_plugin_error():
    class Plugin:
        @pipesph.hookimpl
        def pipesph_register_tools(self):
            _class_creation_interrupted()

    pm = pluggy.PluginManager("pipesph")
    pm.add_hookspecs(hookspecs)
    pm.register(Plugin(), name="interrupted")
    with pytest.raises(KeyboardInterrupt, match="SIGINT"):
        registry._call(pm, "pipesph_register_tools")


def test_a_command_ending_in_a_wrapped_signal_exits_4(monkeypatch, capsys):
    def interrupted_command(args):
        try:
            _class_creation_interrupted()
        except RuntimeError as exc:  # 3.11: what reaches the command line
            raise RuntimeError("while loading a tool") from exc
        return cli.EXIT_OK

    monkeypatch.setitem(cli.COMMANDS, "plugins", interrupted_command)
    assert cli.main(["plugins"]) == 4
    err = capsys.readouterr().err
    assert "interrupted by SIGINT" in err and "internal error" not in err


HELPER = """
import sys
from pipesph.cli import keep_exit_status
try:
    exec("raise KeyboardInterrupt('SIGINT')")  # as a dataclass's generated code would
except KeyboardInterrupt:
    status = 4
sys.exit(keep_exit_status(status) if sys.argv[1] == "kept" else status)
"""


def test_python_dash_m_keeps_exit_status_4_after_a_handled_interrupt(tmp_path):
    (tmp_path / "interrupted_helper.py").write_text(HELPER)
    codes = {}
    for how in ("kept", "plain"):
        codes[how] = subprocess.run([sys.executable, "-m", "interrupted_helper", how],
                                    cwd=tmp_path, capture_output=True).returncode
    assert codes["kept"] == 4
    # without it CPython ends the -m process by SIGINT (the reason the function exists)
    assert codes["plain"] in (-2, 130)


def test_an_interrupted_run_keeps_its_own_message_where_to_resume(monkeypatch, capsys):
    """A RunInterrupted (raised from the KeyboardInterrupt, exit status 4) is not unwrapped:
    its message says where to resume."""
    from pipesph.execution.execute import RunInterrupted

    def interrupted_run(args):
        try:
            raise KeyboardInterrupt("SIGINT")
        except KeyboardInterrupt as exc:
            raise RunInterrupted("interrupted by SIGINT before the run could stop cleanly; "
                                 "continue with `pipesph resume OUT`") from exc

    monkeypatch.setitem(cli.COMMANDS, "plugins", interrupted_run)
    assert cli.main(["plugins"]) == 4
    assert "continue with `pipesph resume OUT`" in capsys.readouterr().err


class _DroppedBySignal:
    """What a signal arriving while a ``__del__`` or weakref callback runs looks like (seen:
    importlib's module-lock callback during start-up): CPython cannot raise the
    KeyboardInterrupt there, prints "Exception ignored in ..." and goes on."""

    def __del__(self):
        raise KeyboardInterrupt("SIGTERM")


def test_a_signal_python_drops_still_ends_the_command_with_4(monkeypatch, capsys):
    def command(args):
        _DroppedBySignal()  # deleted at once
        return cli.EXIT_OK

    monkeypatch.setitem(cli.COMMANDS, "plugins", command)
    assert cli.main(["plugins"]) == 4
    err = capsys.readouterr().err
    assert "interrupted by SIGTERM" in err and "Exception ignored" not in err, err


def test_a_run_whose_start_up_signal_was_dropped_stops_before_its_first_step(
        monkeypatch, capsys, tmp_path):
    run = cli.COMMANDS["run"]

    def dropped_then_run(args):
        _DroppedBySignal()
        return run(args)

    monkeypatch.setitem(cli.COMMANDS, "run", dropped_then_run)
    out = tmp_path / "run"
    assert cli.main(["run", str(PIPELINES / "heun.toml"), "--set", "nx=8", "--set",
                     "t_end=0.0025", "--out", str(out), "-q"]) == 4
    err = capsys.readouterr().err
    assert "interrupted by SIGTERM" in err and "Exception ignored" not in err, err
    record = json.loads((out / "run.json").read_text())
    assert record["status"] == "interrupted" and record["steps"] == 0, record
