"""Plugin contracts checked at load, one line naming the plugin; ``--disable-plugin`` and
``PIPESPH_DISABLE_PLUGINS`` leave a plugin out.

Each test installs throw-away plugins as real distributions (a ``*.dist-info`` folder with
an ``entry_points.txt`` on ``PYTHONPATH``) and runs ``pipesph`` in a subprocess, as a user
who pip-installed them would.
"""
from __future__ import annotations

import os
import textwrap

import pytest
from cli_processes import finish, start

from pipesph.engine.contracts import pair_term_problem

HEADER = "from pipesph import Field, PairTerm, hookimpl, Tool\nimport numba\n"


def _install(site, dist: str, module: str, source: str):
    (site / f"{module}.py").write_text(HEADER + textwrap.dedent(source))
    info = site / f"{dist.replace('-', '_')}-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {dist}\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(f"[pipesph]\n{module} = {module}\n")


def _pipesph(site, *args, env=None):
    path = os.pathsep.join([str(site), os.environ.get("PYTHONPATH", "")])
    return finish(start(*args, env={"PYTHONPATH": path, **(env or {})}), timeout=120)


GOOD_TERM = '''
@numba.njit
def volume_pair(i, j, dx, dy, dz, r, h, w, gw, m, rho):
    return (m[j] / rho[j] * w,)

class Volume(PairTerm):
    name = "term.test_volume"
    pair = volume_pair
    reads = ("m", "rho")
    writes = (Field("vol_sum", units="1"),)

@hookimpl
def pipesph_register_tools():
    return [Volume]
'''


def test_a_misspelt_hook_is_an_error_naming_the_plugin(tmp_path):
    _install(tmp_path, "typo-plugin", "typo_plugin", '''
    @hookimpl
    def pipesph_register_tool():
        return []
    ''')
    rc, _out, err = _pipesph(tmp_path, "tools")
    assert rc == 2, err
    line = err.strip()
    assert len(line.splitlines()) == 1, err
    assert "'typo_plugin'" in line and "'pipesph_register_tool' is not a pipesph hook" in line
    assert "did you mean 'pipesph_register_tools'" in line and "--disable-plugin typo_plugin" in line
    rc, _out, err = _pipesph(tmp_path, "--disable-plugin", "typo_plugin", "tools")
    assert rc == 0, err


@pytest.mark.parametrize("body, expected", [
    ("def volume_pair(i, j, dx, dy, dz, r, h, w, gw, rho, m):",
     "takes (rho, m) after the fixed arguments, but the term reads (m, rho)"),
    ("def volume_pair(i, j, dx, dy, dz, r, h, w):", "fewer than the 9 fixed arguments"),
])
def test_a_pair_function_that_does_not_match_its_inputs_is_an_error(tmp_path, body, expected):
    source = GOOD_TERM.replace("def volume_pair(i, j, dx, dy, dz, r, h, w, gw, m, rho):", body)
    _install(tmp_path, "bad-args", "bad_args", source)
    rc, _out, err = _pipesph(tmp_path, "plugins")
    assert rc == 2 and len(err.strip().splitlines()) == 1, err
    assert "plugin 'bad_args', term 'term.test_volume'" in err and expected in err, err


def test_a_pair_function_returning_the_wrong_count_is_an_error(tmp_path):
    source = GOOD_TERM.replace("return (m[j] / rho[j] * w,)", "return (w, gw)")
    _install(tmp_path, "bad-returns", "bad_returns", source)
    rc, _out, err = _pipesph(tmp_path, "plugins")
    assert rc == 2, err
    assert "returns 2 numbers, but the term writes 1 (vol_sum" in err, err


def test_contract_checker_accepts_every_shipped_term():
    from pipesph.engine.registry import get_registry

    reg = get_registry()
    terms = [cls for cls in reg.tools.values() if getattr(cls, "pair", None) is not None]
    assert len(terms) >= 8
    assert [pair_term_problem(cls) for cls in terms] == [None] * len(terms)


def test_one_name_from_two_plugins_names_both_distributions(tmp_path):
    _install(tmp_path, "first-plugin", "first_plugin", GOOD_TERM)
    _install(tmp_path, "second-plugin", "second_plugin", GOOD_TERM)
    rc, _out, err = _pipesph(tmp_path, "tools")
    assert rc == 2, err
    assert "'term.test_volume' registered twice" in err, err
    assert "first-plugin 0.1" in err and "second-plugin 0.1" in err, err
    rc, out, err = _pipesph(tmp_path, "--disable-plugin", "second-plugin", "tools")
    assert rc == 0 and "term.test_volume" in out, err


def test_a_plugin_that_fails_to_import_is_skipped_with_one_warning(tmp_path):
    _install(tmp_path, "broken-plugin", "broken_plugin", "import no_such_module_here\n")
    _install(tmp_path, "fine-plugin", "fine_plugin", GOOD_TERM)
    rc, out, err = _pipesph(tmp_path, "tools")
    assert rc == 0, err
    warned = [ln for ln in err.splitlines() if "broken_plugin" in ln]
    assert len(warned) == 1 and warned[0].startswith("pipesph: warning: plugin 'broken_plugin'")
    assert "No module named 'no_such_module_here'" in warned[0] and "skipped" in warned[0]
    assert "term.test_volume" in out  # the rest works, other plugins included
    rc, out, err = _pipesph(tmp_path, "plugins")
    assert rc == 0 and "skipped: failed to import" in out, out


def test_disable_plugin_by_flag_and_by_environment(tmp_path):
    _install(tmp_path, "fine-plugin", "fine_plugin", GOOD_TERM)
    rc, out, err = _pipesph(tmp_path, "plugins", "--disable-plugin", "fine_plugin")
    assert rc == 0 and "disabled" in out and "fine-plugin" in out, err
    rc, out, err = _pipesph(tmp_path, "tools", env={"PIPESPH_DISABLE_PLUGINS": "deltasph,fine-plugin"})
    assert rc == 0 and "term.test_volume" not in out and "deltasph" not in out, err
    rc, out, err = _pipesph(tmp_path, "plugins", "--disable-plugin", "fine_plugn")
    assert rc == 0 and "no such plugin; did you mean 'fine_plugin'" in err, err
    rc, _out, err = _pipesph(tmp_path, "plugins", "--disable-plugin", "pipesph")
    assert rc == 2 and "cannot be disabled" in err, err


# --- contracts an adversarial plugin author broke (each was accepted, or named nothing) -------

@pytest.mark.parametrize("param, expected", [
    ('Param(float, "abc")', "key 'beta': the default 'abc' fails its declaration: expected a number"),
    ('Param(float, -1.0, check=lambda v: None if v > 0 else "a value > 0")',
     "the default -1.0 fails its declaration: expected a value > 0"),
    ('Param(str, "zzz", choices=("a", "b"))', "expected one of 'a', 'b', got 'zzz'"),
])
def test_a_default_that_fails_its_own_declaration_is_refused_at_load(tmp_path, param, expected):
    _install(tmp_path, "bad-default", "bad_default", f'''
    from pipesph import Param

    class BadDefault(Tool):
        name = "test.bad_default"
        beta = {param}

    @hookimpl
    def pipesph_register_tools():
        return [BadDefault]
    ''')
    rc, _out, err = _pipesph(tmp_path, "tools")
    assert rc == 2 and len(err.strip().splitlines()) == 1, err
    assert "plugin 'bad_default', tool 'test.bad_default'" in err and expected in err, err
    assert "--disable-plugin bad_default" in err


def test_every_shipped_default_passes_its_declaration():
    from pipesph.engine.contracts import default_problem
    from pipesph.engine.registry import get_registry

    tools = get_registry().tools
    assert {name: default_problem(cls) for name, cls in tools.items()} == \
        {name: None for name in tools}


@pytest.mark.parametrize("hook, expected", [
    ('raise RuntimeError("boom")', "raised in pipesph_register_tools: RuntimeError: boom"),
    ("return Tool", "pipesph_register_tools must return a list, got type"),
    ("return [object]", "registered <class 'object'>, which is not a Tool subclass"),
])
def test_a_register_hook_that_fails_says_how_to_leave_the_plugin_out(tmp_path, hook, expected):
    _install(tmp_path, "bad-hook", "bad_hook", f'''
    @hookimpl
    def pipesph_register_tools():
        {hook}
    ''')
    rc, _out, err = _pipesph(tmp_path, "tools")
    assert rc == 2 and expected in err and "--disable-plugin bad_hook" in err, err


CONSTANT_TERM = GOOD_TERM.replace(
    "def volume_pair(i, j, dx, dy, dz, r, h, w, gw, m, rho):",
    "def volume_pair(i, j, dx, dy, dz, r, h, w, gw, m, rho, scale):").replace(
    '    writes = (Field("vol_sum", units="1"),)',
    '    writes = (Field("vol_sum", units="1"),)\n\n    def constants(self):\n'
    '        return (1.0, 2.0)')
USE_TERM = '''[[edit]]
op = "append"
target = "sums"
  [[edit.tools]]
  id = "volume"
  tool = "term.test_volume"
'''


def test_constants_that_the_pair_function_does_not_take_are_refused_by_check(tmp_path):
    _install(tmp_path, "bad-constants", "bad_constants", CONSTANT_TERM)
    modifier = tmp_path / "use_volume.toml"
    modifier.write_text(USE_TERM)
    rc, out, err = _pipesph(tmp_path, "check", "pipesph:heun.toml", "--with", modifier)
    assert rc == 2 and "OK" not in out, err
    assert "tool 'initial.sums.volume'" in err and "takes 3 arguments after the 9 fixed ones, but the " \
        "term passes 2 inputs and 2 constants" in err and "plugin 'bad_constants'" in err, err


@pytest.mark.parametrize("method", ["configure", "validate"])
def test_a_bug_in_a_tools_own_checks_names_the_file_tool_and_plugin(tmp_path, method):
    _install(tmp_path, "buggy", "buggy", f'''
    class Buggy(Tool):
        name = "test.buggy"

        def {method}(self):
            return self.no_such_attribute

    @hookimpl
    def pipesph_register_tools():
        return [Buggy]
    ''')
    modifier = tmp_path / "use_buggy.toml"
    modifier.write_text('[[edit]]\nop = "insert_after"\ntarget = "rates"\n  [[edit.tools]]\n'
                        '  id = "buggy"\n  tool = "test.buggy"\n')
    rc, _out, err = _pipesph(tmp_path, "check", "pipesph:heun.toml", "--with", modifier)
    assert rc == 1 and "internal error" not in err, err
    assert f"use_buggy.toml, tool 'initial.buggy' (test.buggy, plugin 'buggy'): {method}() raised " \
        "AttributeError" in err, err


def test_tools_name_of_a_disabled_plugin_says_it_was_left_out(tmp_path):
    _install(tmp_path, "fine-plugin", "fine_plugin", GOOD_TERM)
    rc, _out, err = _pipesph(tmp_path, "--disable-plugin", "fine_plugin", "tools",
                             "term.test_volume")
    assert rc == 2 and "left out by --disable-plugin" in err and "'fine_plugin'" in err, err
