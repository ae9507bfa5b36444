"""Shared fixtures: numba threads fixed, a per-session cache folder for fused loops."""
import os
from pathlib import Path

import pytest
import xarray as xr

ROOT = Path(__file__).resolve().parents[1]
PIPELINES = ROOT / "pipelines"


def load_nc(path) -> xr.Dataset:
    """A NetCDF output (series.nc, particles.nc) read into memory, the file closed."""
    with xr.open_dataset(path) as ds:
        return ds.load()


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


# --- "pytest per tool": the ``tool`` marker and the registry coverage check ------------------
# Every unit test of a tool is marked ``@pytest.mark.tool("eos.linear", ...)``.  The plugin
# below (registered globally, so it also sees the plugin tests under plugins/*/tests/) records
# the marked names of every collected test and which test files were collected;
# tests/test_tool_coverage.py compares them with the registry.
TOOL_MARKER = "tool(*names): the registered tools, terms or cases the test runs alone"


class ToolCoverage:
    """What the session collected: tool names marked by tests, and the test files seen."""

    def __init__(self, config):
        self.config = config
        self.marked: dict[str, set[str]] = {}  # tool name -> node ids of the tests marking it
        self.files: set[Path] = set()  # test modules collected (also those without items)
        self.done = False

    def pytest_collectreport(self, report):
        nodeid = report.nodeid.split("::")[0]
        if nodeid.endswith(".py") and "::" not in report.nodeid:
            self.files.add((self.config.rootpath / nodeid).resolve())

    @pytest.hookimpl(tryfirst=True)  # before -k / -m / --deselect drop any item
    def pytest_collection_modifyitems(self, items):
        for item in items:
            self.files.add(Path(item.path).resolve())
            for mark in item.iter_markers("tool"):
                for name in mark.args:
                    self.marked.setdefault(str(name), set()).add(item.nodeid)
        self.done = True

    def expected_files(self) -> set[Path]:
        """Every test module under the configured testpaths (what a plain run collects)."""
        root = self.config.rootpath
        patterns = self.config.getini("python_files") or ["test_*.py", "*_test.py"]
        found = set()
        for folder in self.config.getini("testpaths") or ["."]:
            base = root / folder
            for pattern in patterns:
                for path in base.rglob(pattern):
                    rel = path.relative_to(root).parts
                    if any(part.startswith(".") or part in ("__pycache__", "build", "dist")
                           or part.endswith(".egg") for part in rel[:-1]):
                        continue
                    found.add(path.resolve())
        return found

    def missing_files(self) -> list[str]:
        """Test modules of the testpaths this session did not collect (a partial run)."""
        root = self.config.rootpath.resolve()
        return sorted(str(p.relative_to(root)) for p in self.expected_files() - self.files)


def pytest_configure(config):
    config.addinivalue_line("markers", TOOL_MARKER)
    if not config.pluginmanager.has_plugin("pipesph-tool-coverage"):
        config.pluginmanager.register(ToolCoverage(config), "pipesph-tool-coverage")


@pytest.fixture
def tool_coverage(request) -> ToolCoverage:
    """The session's record of ``tool`` marks and collected test files."""
    return request.config.pluginmanager.get_plugin("pipesph-tool-coverage")


@pytest.fixture(scope="module")
def one_numba_thread():
    """A few hundred particles: a parallel region costs more than it saves (and far more when
    the machine is shared), so a module's tests run on one thread and the setting is restored
    after (``pytestmark = pytest.mark.usefixtures("one_numba_thread")``)."""
    import numba

    before = numba.get_num_threads()
    numba.set_num_threads(1)
    yield
    numba.set_num_threads(before)
