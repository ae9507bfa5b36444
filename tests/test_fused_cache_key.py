"""The fused loop's cache key covers every function the terms and the kernel reach.

A plugin package is written to ``tmp_path``: ``helpers.py`` (a jitted ``scale``) and
``terms.py``, whose jitted pair function calls it both as ``scale()`` (``from .helpers import
scale``) and as ``helpers.scale()``. Fused loops of it (ordered pairs and each pair once) run
in a subprocess; ``helpers.py`` is edited; a new subprocess with the same pipesph and numba
cache folders, none cleared, must see the edit in both outputs of both loops.
"""
from __future__ import annotations

import importlib
import json
import os
import platform
import subprocess
import sys

import numba
import numpy as np
import pytest

from pipesph.neighbours import fused_loop as fl
from pipesph.neighbours import jit_copies, source_key
from pipesph.physics.kernels import WENDLAND_QUINTIC
from pipesph.physics.pair_terms import shepard_gradient_pair, shepard_pair

HELPERS = """\
import numba


@numba.njit(cache=True)
def scale():
    return {value}
"""

TERMS = """\
import numba

from . import helpers
from .helpers import scale


@numba.njit(cache=True)
def pair(i, j, dx, dy, dz, r, h, w, gw, m):
    return (scale() * m[j] * w, helpers.scale() * m[j] * w)
"""

CYCLE = """\
import numba

from . import cycle


def ping(k):
    return pong(k - 1) if k > 0 else 0


def pong(k):
    return cycle.ping(k - 1) if k > 0 else 1


@numba.njit
def loop_a(k):
    return loop_b(k)


@numba.njit
def loop_b(k):
    return k
"""

SCRIPT = """\
import json
import numpy as np
from pipesph.neighbours.cell_list import build_cell_list
from pipesph.neighbours.fused_loop import fused_loop, module_name
from pipesph.physics.kernels import WENDLAND_QUINTIC
from {package}.terms import pair

rng = np.random.default_rng(0)
n, h = 60, 0.1
r = rng.uniform(0.0, 1.0, (n, 2))
cl = build_cell_list(r, 2.0 * h, [False, False], [0.0, 0.0], [1.0, 1.0])
r = np.ascontiguousarray(r[cl.order])
m = rng.uniform(0.5, 1.5, n)
spec = [(pair, 1, 0, [False, False])]
out = {{}}
for kind, syms, csize in (("ordered", None, ()), ("once", ["swap"], (16,))):
    loop = fused_loop(2, WENDLAND_QUINTIC, spec, syms)
    a, b = np.zeros(n), np.zeros(n)
    loop(r, cl.cell_of, cl.seg_ptr, cl.seg_start, cl.seg_end, cl.seg_shift, h, 1.0, 1.0,
         2.0 * h, *csize, m, a, b)
    out[kind] = {{"name": module_name(2, WENDLAND_QUINTIC, spec, syms),
                 "from_import": float(a.sum()), "module_attr": float(b.sum()),
                 "cache_hits": sum(loop.stats.cache_hits.values())}}
print(json.dumps(out))
"""


@pytest.fixture
def plugin(tmp_path):
    """(root folder to put on sys.path, package name, package folder)."""
    name = f"cachekey_{tmp_path.name.replace('-', '_')}"
    package = tmp_path / "plugins" / name
    package.mkdir(parents=True)
    (package / "__init__.py").write_text("")
    (package / "helpers.py").write_text(HELPERS.format(value="2.0"))
    (package / "terms.py").write_text(TERMS)
    (package / "cycle.py").write_text(CYCLE)
    yield tmp_path / "plugins", name, package
    for mod in [m for m in sys.modules if m == name or m.startswith(name + ".")]:
        del sys.modules[mod]


def _run(root, name, caches):
    env = dict(os.environ, PIPESPH_CACHE_DIR=str(caches / "pipesph"),
               NUMBA_CACHE_DIR=str(caches / "numba"), PYTHONDONTWRITEBYTECODE="1",
               PYTHONPATH=os.pathsep.join([str(root), os.environ.get("PYTHONPATH", "")]))
    done = subprocess.run([sys.executable, "-c", SCRIPT.format(package=name)], env=env,
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads(done.stdout.strip().splitlines()[-1])


def test_an_edited_helper_changes_the_result_without_clearing_a_cache(plugin, tmp_path):
    root, name, package = plugin
    caches = tmp_path / "caches"
    first = _run(root, name, caches)
    again = _run(root, name, caches)
    (package / "helpers.py").write_text(HELPERS.format(value="3.0"))  # same size
    edited = _run(root, name, caches)
    for kind in ("ordered", "once"):
        assert first[kind]["from_import"] > 0.0
        assert first[kind]["module_attr"] == pytest.approx(first[kind]["from_import"],
                                                           rel=1e-12)
        # nothing changed: the same module, loaded from numba's cache
        assert again[kind]["name"] == first[kind]["name"]
        assert again[kind]["cache_hits"] >= 1
        assert again[kind]["from_import"] == first[kind]["from_import"]
        # the helper changed: another module, compiled anew, with the new helper
        assert edited[kind]["name"] != first[kind]["name"]
        assert edited[kind]["cache_hits"] == 0
        for style in ("from_import", "module_attr"):
            assert edited[kind][style] == pytest.approx(1.5 * first[kind][style], rel=1e-12)


def _spec():
    return [(shepard_pair, 2, 0, [False]), (shepard_gradient_pair, 2, 0, [True])]


@pytest.mark.parametrize("symmetries", [None, ["swap", "swap"]])
def test_module_name_follows_the_versions_and_nothing_else(monkeypatch, symmetries):
    name = fl.module_name(2, WENDLAND_QUINTIC, _spec(), symmetries)
    assert fl.module_name(2, WENDLAND_QUINTIC, _spec(), symmetries) == name
    assert fl.module_name(3, WENDLAND_QUINTIC, _spec(), symmetries) != name
    with monkeypatch.context() as m:
        m.setattr(numba, "__version__", numba.__version__ + ".other")
        assert fl.module_name(2, WENDLAND_QUINTIC, _spec(), symmetries) != name
    assert fl.module_name(2, WENDLAND_QUINTIC, _spec(), symmetries) == name
    with monkeypatch.context() as m:
        m.setattr(np, "__version__", np.__version__ + ".other")
        assert fl.module_name(2, WENDLAND_QUINTIC, _spec(), symmetries) != name
    with monkeypatch.context() as m:
        m.setattr(platform, "python_version", lambda: "3.0.0")
        assert fl.module_name(2, WENDLAND_QUINTIC, _spec(), symmetries) != name
    assert fl.module_name(2, WENDLAND_QUINTIC, _spec(), symmetries) == name


def test_the_walk_follows_helpers_across_modules(plugin, monkeypatch):
    root, name, package = plugin
    monkeypatch.syspath_prepend(str(root))
    terms = importlib.import_module(f"{name}.terms")
    helpers = importlib.import_module(f"{name}.helpers")
    reached = source_key.reached([terms.pair])
    assert reached[0] is terms.pair.py_func
    assert helpers.scale.py_func in reached
    assert all(not source_key.is_external(f) for f in reached)  # numba itself is not walked
    key = source_key.source_key([terms.pair])
    assert source_key.source_key([terms.pair]) == key
    # the helper's source changes (in place, not re-imported): the key changes
    (package / "helpers.py").write_text(HELPERS.format(value="2.5"))
    assert source_key.source_key([terms.pair]) != key
    spec = [(terms.pair, 1, 0, [False, False])]
    before = fl.module_name(2, WENDLAND_QUINTIC, spec)
    (package / "helpers.py").write_text(HELPERS.format(value="2.0"))
    assert source_key.source_key([terms.pair]) == key
    assert fl.module_name(2, WENDLAND_QUINTIC, spec) != before


def test_cycles_end(plugin, monkeypatch):
    root, name, _ = plugin
    monkeypatch.syspath_prepend(str(root))
    cycle = importlib.import_module(f"{name}.cycle")
    reached = source_key.reached([cycle.ping, cycle.loop_a])
    assert {cycle.ping, cycle.pong, cycle.loop_a.py_func, cycle.loop_b.py_func} <= set(reached)
    assert len(reached) == len(set(reached))
    assert jit_copies.fresh(cycle.loop_a)(3) == 3


def test_fresh_copies_use_no_cache_of_their_own(plugin, monkeypatch):
    root, name, _ = plugin
    monkeypatch.syspath_prepend(str(root))
    terms = importlib.import_module(f"{name}.terms")
    helpers = importlib.import_module(f"{name}.helpers")
    copy = jit_copies.fresh(terms.pair, inline="always")
    assert copy is jit_copies.fresh(terms.pair, inline="always")  # memoised
    assert copy is not jit_copies.fresh(terms.pair)
    assert copy.targetoptions["inline"] == "always"
    namespace = copy.py_func.__globals__
    scale = namespace["scale"]
    assert scale is not helpers.scale and scale.py_func.__code__ is helpers.scale.py_func.__code__
    assert namespace["helpers"] is not helpers and namespace["helpers"].scale is scale
    assert terms.pair.py_func.__globals__["scale"] is helpers.scale  # the original untouched
    for disp in (copy, scale):
        assert type(disp._cache).__name__ == "NullCache"
    m = np.ones(3)
    assert copy(0, 1, 0.0, 0.0, 0.0, 0.0, 1.0, 0.5, 0.0, m) == (1.0, 1.0)


def test_the_loops_call_fresh_copies():
    """Existing configurations: the loops call fresh copies; their bodies are as before."""
    lines = fl.generate_source(2, WENDLAND_QUINTIC, _spec()).splitlines()
    assert {"kernel_f = fresh(_kernel_f)", "term0 = fresh(_term0)",
            "                t0 = term0(i, j, dx, dy, dz, rr, h, w, gw, a0_0, a0_1)",
            "                s0 += t0[0]"} <= set(lines)
    lines = fl.generate_source_once(3, WENDLAND_QUINTIC, _spec(), ["swap", "symmetric"])
    lines = lines.splitlines()
    assert {"term1 = fresh(_term1, inline='always')",
            "                v0 = term0(j, i, -dx, -dy, -dz, rr, h, w, gw, a0_0, a0_1)",
            "                buf[jb + j, 0] += v0[0]",
            "                buf[jb + j, 1] += t1[0]"} <= set(lines)
