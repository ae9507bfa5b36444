"""What a new user meets first: a file, reference or run folder that is not there suggests
the close matches, in one line, exit status 2."""
from __future__ import annotations

import json

from cli_processes import cli
from conftest import ROOT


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

