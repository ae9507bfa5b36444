"""A run keeps BLAS to one thread: OpenBLAS's spinning worker otherwise takes a core from
numba's pair loops (pipesph/execution/blas_threads.py)."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from pipesph.engine.errors import PipelineError
from pipesph.execution.blas_threads import ENV, blas_thread_count

PIPELINES = Path(__file__).resolve().parents[1] / "pipelines"

# a fresh interpreter: the limit is process-wide and stays, so the test's own process must
# not decide the answer
PROBE = """
import json, sys
import numpy
from threadpoolctl import threadpool_info, threadpool_limits
threadpool_limits(limits=2, user_api="blas")   # what an idle 2-core machine starts with
from pipesph.api import run
run(sys.argv[1], {"nx": 8, "steps": 2}, out_dir=sys.argv[2], quiet=True)
print(json.dumps([p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas"]))
"""


@pytest.mark.parametrize("setting, expected", [(None, 1), ("3", 3)])
def test_a_run_sets_the_blas_thread_count(tmp_path, monkeypatch, setting, expected):
    if setting is None:
        monkeypatch.delenv(ENV, raising=False)
    else:
        monkeypatch.setenv(ENV, setting)
    res = subprocess.run([sys.executable, "-c", PROBE, str(PIPELINES / "heun.toml"),
                          str(tmp_path / "run")], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    counts = json.loads(res.stdout.strip().splitlines()[-1])
    if not counts:
        pytest.skip("numpy here has no BLAS that threadpoolctl can see")
    assert set(counts) == {expected}


def test_zero_leaves_blas_alone_and_a_bad_value_names_the_variable(monkeypatch):
    monkeypatch.setenv(ENV, "0")
    assert blas_thread_count() == 0
    monkeypatch.setenv(ENV, "two")
    with pytest.raises(PipelineError, match=f"{ENV}.*whole number >= 0.*'two'"):
        blas_thread_count()
