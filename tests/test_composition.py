"""Composition: packaged pipelines (MODULE:PATH), case x scheme x modifier, no silent drops."""
from __future__ import annotations

import itertools
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from conftest import PIPELINES, ROOT

from pipesph.api import load, run
from pipesph.cli import main
from pipesph.engine.errors import PipelineError
from pipesph.engine.loader import load_document
from pipesph.engine.references import pipeline_files, pipeline_packages

CASES = ["pipesph:cases/jets.toml", "pipesph:cases/tgv.toml"]
SCHEMES = ["pipesph:schemes/euler.toml", "pipesph:schemes/heun.toml",
           "pipesph:schemes/midpoint.toml", "pipesph:schemes/rk4.toml"]
MODIFIERS = {"pipesph:modifiers/energy_exact.toml": {"eos_discrete_gradient"},
             "pipesph_deltasph:deltasph.toml": {"diffusion", "delta_power"}}
TINY = {"nx": 12, "output_every": 10**6, "checkpoint_every": 10**6}


def compose(tmp_path, case, scheme, modifiers=(), name="composed"):
    path = tmp_path / f"{name}.toml"
    mods = ", ".join(f'"{m}"' for m in modifiers)
    path.write_text(f'[pipeline]\nextend = ["{case}", "{scheme}"]\nmodifiers = [{mods}]\n')
    return path


def ids(pipeline) -> set[str]:
    return {t.id.rsplit(".", 1)[-1] for t in pipeline.walk()}


def test_installed_packages_ship_their_pipelines():
    assert pipeline_packages()[:1] == ["pipesph"]
    assert "pipesph_deltasph" in pipeline_packages()
    refs = [ref for ref, _ in pipeline_files("pipesph")]
    for ref in [*CASES, *SCHEMES, "pipesph:common/wcsph.toml",
                "pipesph:modifiers/energy_exact.toml", "pipesph:implicit_midpoint.toml"]:
        assert ref in refs
    # one source of truth: the packaged folder is the checkout's top-level pipelines/
    assert sorted(p.name for p in (ROOT / "pipelines").rglob("*.toml")) == \
        sorted(Path(r.split(":")[1]).name for r in refs)


def test_pipelines_command_lists_core_and_plugin_files(capsys):
    assert main(["pipelines"]) == 0
    out = capsys.readouterr().out
    assert "pipesph:schemes/midpoint.toml" in out and "pipesph_deltasph:deltasph.toml" in out
    assert "Shared WC-SPH physics" in out  # the one-line description


@pytest.mark.parametrize("case,scheme,mods", [
    (c, s, m) for c, s in itertools.product(CASES, SCHEMES)
    for m in [(), *[(k,) for k in MODIFIERS], tuple(MODIFIERS)]])
def test_every_case_scheme_modifier_composition_resolves(tmp_path, case, scheme, mods):
    pipeline = load(compose(tmp_path, case, scheme, mods))
    found = ids(pipeline)
    for mod in mods:
        assert MODIFIERS[mod] <= found, (mod, MODIFIERS[mod] - found)
    assert pipeline.document["modifiers"] == list(mods)
    case_tool = "case.jets" if "jets" in case else "case.taylor_green"
    assert any(t.name == case_tool for t in pipeline.walk())
    step = {"euler": "euler.increments", "heun": "heun.predictor", "midpoint": "midpoint.relax",
            "rk4": "rk4.stage"}
    assert any(t.name == step[Path(scheme).stem] for t in pipeline.walk())
    if "energy_exact" in " ".join(mods):  # the replaced EOS is gone from every evaluation
        assert "eos_point" not in found


@pytest.mark.slow
@pytest.mark.parametrize("case,scheme", list(itertools.product(CASES, SCHEMES)))
def test_every_composition_with_all_modifiers_runs_a_few_steps(tmp_path, case, scheme):
    size = {"t_end": 0.0015} if "jets" in case else {"t_end": 0.03, "nx": 16, "h_over_dx": 2.0}
    result = run(compose(tmp_path, case, scheme, tuple(MODIFIERS)), {**TINY, **size},
                 out_dir=tmp_path / "out")
    s = result.state.scalars
    assert s["step"] >= 2
    assert np.isfinite(s["P_delta"]) and np.isfinite(s["E_total"])


def test_modifier_on_the_command_line_equals_the_header(tmp_path):
    a = load_document("pipesph:implicit_midpoint.toml", modifiers=["pipesph:modifiers/energy_exact.toml"])
    b = load_document(PIPELINES / "implicit_midpoint_exact.toml")
    assert a["tools"] == b["tools"] and a["blocks"] == b["blocks"]
    assert {k: v for k, v in a["parameters"].items()} == b["parameters"]


def test_cli_with_flag(capsys):
    rc = main(["check", "pipesph:tgv_heun.toml", "--with", "pipesph_deltasph:deltasph.toml"])
    assert rc == 0
    assert "OK" in capsys.readouterr().out


def test_modifier_edit_with_a_missing_target_names_the_modifier_and_id(write):
    mod = write("mods/bad.toml", '[[edit]]\nop = "insert_after"\ntarget = "sumz"\n'
                '  [[edit.tools]]\n  id = "x"\n  tool = "eos.linear"\n  c0 = 1.0\n')
    with pytest.raises(PipelineError) as err:
        load_document("pipesph:heun.toml", modifiers=[str(mod)])
    assert "bad.toml" in str(err.value) and "'sumz'" in str(err.value)
    assert "did you mean 'sums'" in str(err.value)


def test_a_modifier_holds_only_parameters_and_edits(write):
    mod = write("m.toml", '[[tools]]\nid = "x"\ntool = "eos.linear"\n')
    with pytest.raises(PipelineError, match="modifier holds only"):
        load_document("pipesph:heun.toml", modifiers=[str(mod)])
    mod = write("m2.toml", '[pipeline]\nextend = "pipesph:cases/tgv.toml"\n')
    with pytest.raises(PipelineError, match="cannot extend"):
        load_document("pipesph:heun.toml", modifiers=[str(mod)])


def test_two_modifiers_setting_one_parameter_differently_is_an_error(write):
    a = write("a.toml", "[parameters]\ntolerance = 1e-6\n")
    with pytest.raises(PipelineError, match="modifier .*set it to"):
        load_document("pipesph:implicit_midpoint.toml",
                      modifiers=["pipesph:modifiers/energy_exact.toml", str(a)])


def test_the_run_file_wins_over_a_modifier(write):
    path = write("p.toml", '[pipeline]\nextend = ["pipesph:cases/jets.toml", '
                 '"pipesph:schemes/midpoint.toml"]\nmodifiers = ["pipesph:modifiers/energy_exact.toml"]\n'
                 '[parameters]\ntolerance = 1e-9\n')
    doc = load_document(path)
    assert doc["parameters"]["tolerance"] == 1e-9
    assert doc["parameters"]["solver"] == "anderson"  # the modifier's, over the scheme's


def test_a_base_that_lists_a_modifier_wins_over_its_parameters(write):
    """A case asking for a modifier sets that modifier's parameters (the dam break's
    wall_clamp = true was silently reset by walls.toml's default before this rule); a base
    that does not list the modifier is overridden by it as before."""
    write("case.toml", '[pipeline]\nextend = ["pipesph:cases/jets.toml", '
                 '"pipesph:schemes/midpoint.toml"]\nmodifiers = '
                 '["pipesph:modifiers/energy_exact.toml"]\n[parameters]\ntolerance = 1e-9\n')
    run = write("run.toml", '[pipeline]\nextend = "case.toml"\n')
    doc = load_document(run)
    assert doc["parameters"]["tolerance"] == 1e-9  # the listing base's
    assert doc["parameters"]["solver"] == "anderson"  # the modifier's, over midpoint.toml's
    cavity = load_document("pipesph_walls:lid_driven_cavity_heun.toml")  # its case sets it
    assert cavity["parameters"]["wall_penetration_tolerance"] == 0.25


def test_sibling_bases_setting_one_parameter_is_refused_unless_resolved(write):
    write("a.toml", '[pipeline]\nextend = "pipesph:common/wcsph.toml"\n[parameters]\nq = 1\n')
    write("b.toml", '[pipeline]\nextend = "pipesph:common/wcsph.toml"\n[parameters]\nq = 2\n')
    both = write("both.toml", '[pipeline]\nextend = ["a.toml", "b.toml"]\n')
    with pytest.raises(PipelineError) as err:
        load_document(both)
    text = str(err.value)
    assert "b.toml" in text and "a.toml" in text and "parameters.q" in text
    fixed = write("fixed.toml", '[pipeline]\nextend = ["a.toml", "b.toml"]\n[parameters]\nq = 3\n')
    assert load_document(fixed)["parameters"]["q"] == 3


def test_a_later_base_never_drops_an_earlier_edit(write):
    """The bug of old: [exact, my_case] lost the exact EOS; now bases merge once, in order."""
    case = write("my_case.toml", '[pipeline]\nextend = "pipesph:cases/tgv.toml"\n'
                 '[parameters]\nc0 = 20.0\n')
    both = write("p.toml", f'[pipeline]\nextend = ["pipesph:implicit_midpoint_exact.toml", "{case}"]\n')
    with pytest.raises(PipelineError, match="neither file extends the other"):
        load_document(both)  # both set the block "case" and c0: refused, not silently mixed
    good = write("good.toml", f'[pipeline]\nextend = ["{case}", "pipesph:schemes/midpoint.toml"]\n'
                 'modifiers = ["pipesph:modifiers/energy_exact.toml"]\n')
    pipeline = load(good)
    assert "eos_discrete_gradient" in ids(pipeline) and "viscosity" in ids(pipeline)
    assert pipeline.document["parameters"]["c0"] == 20.0


def test_redefining_a_block_an_ancestor_edited_is_reported_as_an_override(write):
    path = write("p.toml", '[pipeline]\nextend = ["pipesph:cases/tgv.toml", "pipesph:schemes/heun.toml"]\n')
    doc = load_document(path)
    assert ("parameters.courant", "pipesph:common/wcsph.toml", "pipesph:cases/tgv.toml") in doc["overridden"]


def test_unused_parameter_in_the_run_file_is_an_error_with_close_matches(write):
    path = write("p.toml", '[pipeline]\nextend = "pipesph:heun.toml"\n[parameters]\nnxx = 30\n')
    with pytest.raises(PipelineError) as err:
        load(path)
    assert "'nxx' is not used by any tool" in str(err.value) and "did you mean 'nx'" in str(err.value)
    assert "parameters.nxx" in str(err.value)


def test_unused_parameter_from_a_modifier_is_a_warning(capsys):
    rc = main(["check", "pipesph:heun.toml", "--with", "pipesph:modifiers/energy_exact.toml"])
    assert rc == 0
    err = capsys.readouterr().err
    assert "warning" in err and "'solver' is not used" in err and "energy_exact.toml" in err


def test_unknown_package_reference_is_a_clear_error(capsys):
    rc = main(["check", "no_such_pkg:x.toml"])
    assert rc == 2
    assert "no installed package named 'no_such_pkg'" in capsys.readouterr().err


@pytest.mark.slow
def test_wheel_ships_pipelines_and_runs_them_outside_the_checkout(tmp_path):
    """Build a wheel, install it (no deps) into a folder, run a packaged pipeline elsewhere."""
    wheels = tmp_path / "wheels"
    subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps",
                    "-w", str(wheels), str(ROOT)], check=True, capture_output=True, timeout=300)
    wheel = next(wheels.glob("pipesph-*.whl"))
    names = zipfile.ZipFile(wheel).namelist()
    for ref, _ in pipeline_files("pipesph"):
        assert "pipesph/pipelines/" + ref.split(":")[1] in names
    target = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--target",
                    str(target), str(wheel)], check=True, capture_output=True, timeout=300)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    env = {**os.environ, "PYTHONPATH": str(target)}
    code = ("import pipesph, sys; from pipesph.engine.references import package_root;"
            "print(pipesph.__file__); print(package_root('pipesph'));"
            "from pipesph.cli import main; sys.exit(main(['run', 'pipesph:implicit_midpoint.toml',"
            "'--set', 'nx=8', '--set', 't_end=0.001', '--quiet', '--out', 'r']))")
    res = subprocess.run([sys.executable, "-c", code], cwd=elsewhere, env=env, capture_output=True,
                         text=True, timeout=600)
    assert res.returncode == 0, res.stderr
    first, root = res.stdout.splitlines()[:2]
    assert first.startswith(str(target)) and root.startswith(str(target))
    assert (elsewhere / "r" / "series.nc").exists()


def test_hook_tracing_prints_every_register_hook_call():
    env = {**os.environ, "PIPESPH_TRACE_HOOKS": "1"}
    res = subprocess.run([sys.executable, "-m", "pipesph.cli", "plugins"], env=env,
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    for hook in ("pipesph_register_tools", "pipesph_register_kernels", "pipesph_register_cases"):
        assert f"finish {hook}" in res.stderr
    assert "deltasph" in res.stdout


def test_every_subpackage_is_listed_for_the_wheel():
    """pyproject lists packages explicitly (pipelines/ is mapped to pipesph.pipelines): a new
    subpackage that is not listed would be missing from a wheel."""
    import tomllib

    listed = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
                 ["packages"])
    found = {".".join(p.parent.relative_to(ROOT).parts) for p in (ROOT / "pipesph").rglob("__init__.py")}
    assert found | {"pipesph.pipelines"} == listed
