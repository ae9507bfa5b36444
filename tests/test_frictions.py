"""What a new user meets first: a file, reference or run folder that is not there suggests
the close matches, in one line, exit status 2."""
from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest
from cli_processes import cli
from conftest import PIPELINES, ROOT


def test_a_missing_pipeline_file_suggests_the_close_ones(capsys, monkeypatch):
    monkeypatch.chdir(ROOT)
    rc, _out, err = cli(capsys, "check", "pipelines/heun2.toml")
    assert rc == 2 and "file does not exist; did you mean pipelines/heun.toml" in err, err
    assert len(err.strip().splitlines()) == 1


def test_a_missing_reference_suggests_the_close_ones(capsys):
    rc, _out, err = cli(capsys, "check", "pipesph:cases/jet.toml")
    assert rc == 2 and "did you mean pipesph:cases/jets.toml" in err, err
    rc, _out, err = cli(capsys, "check", "pipesph_shiftin:shifting.toml")
    assert rc == 2 and "did you mean 'pipesph_shifting'" in err, err


def test_resume_of_a_folder_that_is_not_a_run_names_the_closest_run(tmp_path, capsys,
                                                                     monkeypatch):
    monkeypatch.chdir(tmp_path)
    run_dir = tmp_path / "runs" / "heun_nx16"
    run_dir.mkdir(parents=True)
    (run_dir / "pipeline.resolved.toml").write_text("[pipeline]\n")
    (run_dir / "run.json").write_text(json.dumps({"status": "finished"}))
    rc, _out, err = cli(capsys, "resume", "runs/heun_nx61")
    assert rc == 2, err
    assert "'runs/heun_nx61' does not exist; did you mean 'runs/heun_nx16'?" in err, err
    (tmp_path / "notes").mkdir()
    rc, _out, err = cli(capsys, "resume", "notes")
    assert rc == 2 and "is not a run folder" in err and "runs/heun_nx16" in err, err



# --- what an adversarial review of the command line found (each was exit 1 or silent) -------

def _pipesph(*args, env=None, stdout=subprocess.PIPE):
    """``python -m pipesph.cli ARGS`` in a child (for what changes process-wide state)."""
    full_env = {**os.environ, **(env or {})}
    return subprocess.run([sys.executable, "-m", "pipesph.cli", *map(str, args)], cwd=ROOT,
                          stdout=stdout, stderr=subprocess.PIPE, text=True, env=full_env,
                          timeout=300)


@pytest.mark.parametrize("setting, expected", [
    ("seed=-1", "key 'seed'"),  # was accepted by check, then exit 1 from numpy at step 0
    ("shift_R=-1", "key 'R'"),
    ("shift_gamma_splash=-1", "key 'gamma_splash'"),
    ("shift_gamma_surface=5", "key 'gamma_surface'"),
])
def test_out_of_range_values_are_refused_by_the_checks(capsys, setting, expected):
    rc, out, err = cli(capsys, "check", PIPELINES / "dam_break.toml", "--set",
                       "perturbation=0.1", "--set", setting)
    assert rc == 2 and expected in err and "OK" not in out, err


def test_a_rank_count_of_zero_is_refused(capsys):
    rc, _out, err = cli(capsys, "check", PIPELINES / "heun.toml", "--ranks", "0")
    assert rc == 2 and "expected a rank count >= 1, got 0" in err, err


def test_an_empty_output_folder_is_refused_not_taken_for_the_default(tmp_path):
    res = _pipesph("run", PIPELINES / "heun.toml", "--out", "")
    assert res.returncode == 2 and "argument --out: expected a folder" in res.stderr, res.stderr


def test_a_closed_output_pipe_ends_quietly_with_the_sigpipe_status():
    read_end, write_end = os.pipe()
    os.close(read_end)  # the reader is gone before anything is written (`| head` finished)
    try:
        res = _pipesph("tools", stdout=write_end)
    finally:
        os.close(write_end)
    assert res.returncode == 141 and res.stderr == "", res.stderr


def test_a_tool_of_a_disabled_plugin_says_the_plugin_was_left_out():
    res = _pipesph("--disable-plugin", "walls", "check", PIPELINES / "dam_break.toml")
    assert res.returncode == 2, res.stderr
    assert "unknown tool 'case.dam_break'" in res.stderr
    assert "left out by --disable-plugin / PIPESPH_DISABLE_PLUGINS: 'walls', which may provide " \
        "it" in res.stderr


def test_a_refused_folder_suggests_resume_only_where_a_resume_can_work(tmp_path, capsys):
    out = tmp_path / "old"
    out.mkdir()
    (out / "run.json").write_text("{}")
    (out / "series.nc").write_bytes(b"")
    rc, _out, err = cli(capsys, "run", PIPELINES / "heun.toml", "--out", out, "-q")
    assert rc == 2 and "holds the outputs of another run" in err, err
    assert "pipesph resume" not in err, err  # no pipeline.resolved.toml: not resumable
    (out / "pipeline.resolved.toml").write_text("[pipeline]\n")
    rc, _out, err = cli(capsys, "run", PIPELINES / "heun.toml", "--out", out, "-q")
    assert rc == 2 and f"continue it with `pipesph resume {out}`" in err, err


LAUNCHED = {"PMI_SIZE": "2", "PIPESPH_MPI": ""}  # as mpiexec -n 2 starts each rank


def test_under_a_launcher_an_input_error_found_before_mpi_starts_is_said_once():
    said = {rank: _pipesph("run", "pipelines/nope.toml", env={**LAUNCHED, "PMI_RANK": rank})
            for rank in ("0", "1")}
    assert {r: res.returncode for r, res in said.items()} == {"0": 2, "1": 2}
    assert "file does not exist" in said["0"].stderr
    assert said["1"].stderr == ""  # rank 0 speaks for the job


def test_a_sweep_under_an_mpi_launcher_is_refused_in_one_line(tmp_path):
    sweep = tmp_path / "s.toml"
    sweep.write_text('[sweep]\npipeline = "pipesph:heun.toml"\n[set]\nnx = 8\n'
                     "[axes]\ncourant = [0.25, 0.5]\n")
    res = _pipesph("sweep", sweep, "--out", tmp_path / "out",
                   env={**LAUNCHED, "PMI_RANK": "0"})
    assert res.returncode == 2, res.stderr
    assert "`pipesph sweep` does not run under an MPI launcher" in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1 and not (tmp_path / "out").exists()
