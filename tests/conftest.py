"""Shared fixtures: numba threads fixed, a per-session cache folder for fused loops."""
import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PIPELINES = ROOT / "pipelines"


@pytest.fixture
def write(tmp_path):
    """write("name.toml", text) -> path inside tmp_path."""
    def _write(name, text):
        path = tmp_path / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
        return path
    return _write


os.environ.setdefault("PIPESPH_CACHE_DIR", str(ROOT / ".pytest_cache" / "pipesph"))
