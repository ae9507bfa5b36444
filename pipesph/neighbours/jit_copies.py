"""Compiled copies of one Python function body.

:func:`parallel_and_serial` jits one body twice, ``parallel=True`` and not (``numba.prange``
is ``range`` in the serial copy), each with its own on-disk cache: numba keys a function's
cache on its file, qualified name and bytecode only, so two dispatchers of one function
object would share (and overwrite) one cache entry.

:func:`fresh` is an uncached dispatcher of a jitted function compiled anew from its Python
code, with every jitted function it reaches (as a global or as ``module.attr``, transitively)
replaced by such a copy. numba's on-disk cache of a function is keyed on that function's
own file: a term whose helper in another file changed would load its stale compilation.
A fused loop built from fresh copies depends only on the sources its own cache key covers
(:mod:`pipesph.neighbours.source_key`); cached, it loads without compiling any of them.
"""
from __future__ import annotations

import threading
import types
from typing import NamedTuple

import numba
from numba.extending import is_jitted

from .source_key import code_names, is_external

__all__ = ["Variants", "copy_function", "fresh", "parallel_and_serial"]


def copy_function(py, suffix: str = "", namespace: dict | None = None, closure=None):
    """A new function object with ``py``'s code, ``suffix`` appended to its (qual)name,
    ``namespace`` as its globals and ``closure`` as its cells (default: ``py``'s own)."""
    fn = types.FunctionType(py.__code__, py.__globals__ if namespace is None else namespace,
                            py.__name__ + suffix, py.__defaults__,
                            py.__closure__ if closure is None else closure)
    fn.__qualname__ = py.__qualname__ + suffix
    fn.__module__ = py.__module__
    fn.__doc__ = py.__doc__
    fn.__kwdefaults__ = py.__kwdefaults__
    return fn


class Variants(NamedTuple):
    """The parallel and the serial dispatcher of one loop body."""

    parallel: object
    serial: object

    def pick(self, parallel: bool):
        return self.parallel if parallel else self.serial


def parallel_and_serial(func) -> Variants:
    """Decorator: ``func`` jitted with ``cache=True``, as ``parallel=True`` (qualname
    ``<name>_par``) and serial (``<name>_ser``) copies; ``numba.prange`` loops in ``func``
    run in parallel in the first, as ``range`` in the second."""
    return Variants(numba.njit(cache=True, parallel=True)(copy_function(func, "_par")),
                    numba.njit(cache=True)(copy_function(func, "_ser")))


_LOCK = threading.RLock()
_FRESH: dict[tuple, object] = {}


def fresh(func, **options):
    """An uncached dispatcher compiling ``func`` (a dispatcher or a plain function) anew,
    with ``func``'s target options updated by ``options`` (e.g. ``inline="always"``).

    Jitted functions it reaches through its globals, closure or ``module.attr`` are fresh
    copies too (with their own options), except those of numba, numpy and the standard
    library. Explicit signatures are dropped: copies compile lazily, for the argument types
    of their callers. Memoised per (function, options) for the life of the process.
    """
    with _LOCK:
        return _fresh(func, options, {})


def _fresh(func, options: dict, memo: dict):
    key = (func, tuple(sorted(options.items())))
    for known in (_FRESH, memo):
        if key in known:
            return known[key]
    py = getattr(func, "py_func", func)
    jitted = is_jitted(func)
    opts = dict(func.targetoptions) if jitted else {"nopython": True}
    opts.update(options)
    namespace = dict(py.__globals__)
    closure = None
    if py.__closure__ is not None:
        closure = tuple(types.CellType() for _ in py.__closure__)
    copy = copy_function(py, namespace=namespace, closure=closure)
    disp = numba.jit(locals=dict(func.locals) if jitted else {}, **opts)(copy)
    memo[key] = disp  # before the callees: a cycle ends here
    names = code_names(py.__code__)
    for name in names:
        if name in namespace:
            namespace[name] = _fresh_value(namespace[name], names, memo)
    for old, new in zip(py.__closure__ or (), closure or ()):
        try:
            new.cell_contents = _fresh_value(old.cell_contents, names, memo)
        except ValueError:  # an empty cell stays empty
            pass
    _FRESH[key] = disp
    return disp


def _fresh_value(value, names, memo):
    """``value`` as a fresh copy sees it: jitted functions copied, modules proxied."""
    if is_jitted(value) and not is_external(value.py_func):
        return _fresh(value, {}, memo)
    if not isinstance(value, types.ModuleType) or is_external(value):
        return value
    key = ("module", value)
    if key in memo:
        return memo[key]
    proxy = types.ModuleType(value.__name__, value.__doc__)
    vars(proxy).update(vars(value))
    memo[key] = proxy  # before the attributes: a cycle of modules ends here
    swaps = {}
    for attr in names:
        if attr in vars(value):
            new = _fresh_value(vars(value)[attr], names, memo)
            if new is not vars(value)[attr]:
                swaps[attr] = new
    if not swaps:
        memo[key] = value
        return value
    vars(proxy).update(swaps)
    return proxy
