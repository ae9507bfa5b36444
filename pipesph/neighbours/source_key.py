"""A digest of everything the compilation of some jitted functions depends on.

:func:`source_key` walks, from each given function (a numba dispatcher through its
``py_func``), the names its code uses (nested code objects included) and resolves them in its
``__globals__`` and closure cells: jitted and plain functions are walked in turn, a module
contributes its source file and, walked in turn, the attributes of it the code names
(``mod.attr``), other values their contents (numbers, strings, tuples, arrays) or their type.
Each function reached contributes its source file, its code object and its jit options.
numba, numpy and the standard library are not walked: their versions and the Python version
are in the key instead (:func:`versions`). Cycles are cut (each function, and each module
attribute, is described once). The key names files by module, not path: a checkout moved
elsewhere keeps its keys.

Not covered: numba extensions registered elsewhere (``@overload`` of a numpy function, ...),
and functions reached only through an attribute of a value that is not a module.
"""
from __future__ import annotations

import hashlib
import inspect
import platform
import sys
import types
from pathlib import Path

import llvmlite
import numba
import numpy as np
from numba.extending import is_jitted

__all__ = ["code_names", "is_external", "reached", "source_key", "versions"]

#: Top-level packages that are not walked (besides the standard library): their versions
#: are in the key.
EXTERNAL = frozenset({"numba", "numpy", "llvmlite"})


def versions() -> tuple[str, ...]:
    """The Python, numba, llvmlite and numpy versions (read at each call)."""
    return (f"{platform.python_implementation()} {platform.python_version()}",
            f"numba {numba.__version__}", f"llvmlite {llvmlite.__version__}",
            f"numpy {np.__version__}")


def code_names(code: types.CodeType) -> tuple[str, ...]:
    """Sorted names (globals and attributes) used by ``code`` and its nested code objects."""
    names: set[str] = set()
    stack = [code]
    while stack:
        c = stack.pop()
        names.update(c.co_names)
        stack += [k for k in c.co_consts if isinstance(k, types.CodeType)]
    return tuple(sorted(names))


def is_external(obj) -> bool:
    """Whether ``obj`` (a module, or anything with ``__module__``) belongs to numba, numpy,
    llvmlite or the standard library."""
    name = obj.__name__ if isinstance(obj, types.ModuleType) else getattr(obj, "__module__", None)
    if not isinstance(name, str):
        return False
    top = name.partition(".")[0]
    return top in EXTERNAL or top in sys.stdlib_module_names


def _code_digest(code: types.CodeType, h) -> None:
    h.update(code.co_code)
    h.update(repr((code.co_names, code.co_varnames, code.co_freevars, code.co_argcount,
                   code.co_kwonlyargcount, code.co_flags)).encode())
    for k in code.co_consts:
        if isinstance(k, types.CodeType):
            _code_digest(k, h)
        else:
            h.update(_literal(k).encode())


def _literal(k) -> str:
    """A deterministic text of a code constant (frozensets sorted: their order varies)."""
    if isinstance(k, frozenset):
        return "frozenset(" + ",".join(sorted(_literal(x) for x in k)) + ")"
    if isinstance(k, tuple):
        return "(" + ",".join(_literal(x) for x in k) + ")"
    return f"{type(k).__name__}:{k!r}"


class _Walk:
    """The items (text lines) describing the functions reached; ``functions`` in order."""

    def __init__(self):
        self.items: set[str] = set()
        self.functions: list = []
        self._seen: set = set()

    def file(self, label: str, path) -> None:
        if ("file", path) in self._seen:
            return
        self._seen.add(("file", path))
        try:
            digest = hashlib.sha1(Path(path).read_bytes()).hexdigest()
        except (TypeError, OSError):
            digest = "none"
        self.items.add(f"file {label} {digest}")

    def function(self, py, disp=None) -> None:
        if py in self._seen or is_external(py):
            return
        self._seen.add(py)
        self.functions.append(py)
        label = f"{py.__module__}.{py.__qualname__}"
        try:
            path = inspect.getsourcefile(py)
        except TypeError:
            path = None
        self.file(str(py.__module__), path)
        h = hashlib.sha1()
        _code_digest(py.__code__, h)
        self.items.add(f"code {label} {h.hexdigest()}")
        names = code_names(py.__code__)
        self.items.add(f"defaults {label} {self.describe(py.__defaults__, names)} "
                       f"{self.describe(py.__kwdefaults__, names)}")
        if disp is not None:
            opts = tuple(sorted(disp.targetoptions.items()))
            local_types = tuple(sorted(disp.locals.items()))
            self.items.add(f"jit {label} {self.describe(opts, names)} "
                           f"{self.describe(local_types, names)}")
        for name in names:
            if name in py.__globals__:
                self.items.add(f"global {label}:{name} "
                               f"{self.describe(py.__globals__[name], names)}")
        for name, cell in zip(py.__code__.co_freevars, py.__closure__ or ()):
            try:
                value = cell.cell_contents
            except ValueError:  # empty cell
                continue
            self.items.add(f"cell {label}:{name} {self.describe(value, names)}")

    def module(self, mod: types.ModuleType, names) -> None:
        if is_external(mod):
            return
        path = getattr(mod, "__file__", None)
        try:
            path = inspect.getsourcefile(mod) or path
        except TypeError:
            pass
        self.file(mod.__name__, path)
        for attr in names:
            if attr in vars(mod) and (mod, attr) not in self._seen:
                self._seen.add((mod, attr))
                self.items.add(f"attr {mod.__name__}.{attr} "
                               f"{self.describe(vars(mod)[attr], names)}")

    def describe(self, v, names) -> str:
        """A deterministic text of ``v``; functions and modules in it are walked."""
        if v is None or isinstance(v, (bool, int, float, complex, str, bytes)):
            return f"{type(v).__name__}:{v!r}"
        if is_jitted(v):
            self.function(v.py_func, v)
            return f"jit {v.py_func.__module__}.{v.py_func.__qualname__}"
        if isinstance(v, types.FunctionType):
            self.function(v)
            return f"function {v.__module__}.{v.__qualname__}"
        if isinstance(v, types.ModuleType):
            self.module(v, names)
            return f"module {v.__name__}"
        if isinstance(v, tuple):
            return (f"{type(v).__qualname__}("
                    + ",".join(self.describe(x, names) for x in v) + ")")
        if isinstance(v, frozenset):
            return "frozenset(" + ",".join(sorted(self.describe(x, names) for x in v)) + ")"
        if isinstance(v, np.ndarray):
            data = hashlib.sha1(np.ascontiguousarray(v).tobytes()).hexdigest()
            return f"array {v.dtype.str} {v.shape} {data}"
        if isinstance(v, np.generic):
            return f"{v.dtype.str}:{v.tobytes().hex()}"
        if isinstance(v, numba.core.types.Type):
            return f"numba type {v}"
        py = getattr(getattr(v, "_dispatcher", None), "py_func", None)  # numba.vectorize
        if isinstance(py, types.FunctionType):
            self.function(py)
            return f"ufunc {py.__module__}.{py.__qualname__}"
        kind = v if isinstance(v, type) else type(v)
        home = sys.modules.get(kind.__module__)
        if home is not None:
            self.module(home, ())  # the source file of the class
        if isinstance(v, type):
            return f"class {v.__module__}.{v.__qualname__}"
        # mutable containers and other objects: by type only (a key must not follow state)
        return f"object {kind.__module__}.{kind.__qualname__}"


def _walk(funcs) -> _Walk:
    walk = _Walk()
    for f in funcs:
        walk.describe(f, ())
    return walk


def reached(funcs) -> list:
    """The Python functions walked from ``funcs`` (``py_func`` of dispatchers), first seen
    first."""
    return list(_walk(funcs).functions)


def source_key(funcs) -> str:
    """Hex sha1 of :func:`versions` and of the sources, code and jit options of every
    function reached from ``funcs`` (dispatchers or plain functions)."""
    h = hashlib.sha1()
    for line in versions() + tuple(sorted(_walk(funcs).items)):
        h.update(line.encode())
        h.update(b"\n")
    return h.hexdigest()
