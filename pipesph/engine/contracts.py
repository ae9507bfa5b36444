"""Plugin contracts checked when the registry loads, before any pipeline is built.

A pair term's ``pair`` function is called by generated code with the arrays of its declared
inputs, in order, after the nine fixed arguments ``(i, j, dx, dy, dz, r, h, w, gw)``; a
mismatch would otherwise surface as a numba typing error deep inside a fused loop, or as
silently wrong sums. Checked here from the class alone: the argument names against the
declared ``reads`` (when the class does not compute its inputs), the number of returned
numbers against the declared ``writes`` (when every ``return`` is a literal tuple); every
parameter's default against its own type, choices and check. Once a term is configured (when a
pipeline is built), the count of its ``inputs()`` and ``constants()`` against the function's
arguments (:func:`pair_constants_problem`).
"""
from __future__ import annotations

import ast
import inspect
import textwrap

from .tool import PairTerm, Tool

FIXED_PAIR_ARGUMENTS = ("i", "j", "dx", "dy", "dz", "r", "h", "w", "gw")


def _declares_statically(cls, method: str) -> bool:
    """Whether ``cls.method`` is the base implementation (the declaration is the class's)."""
    return getattr(cls, method) is getattr(PairTerm, method, None) or \
        getattr(cls, method) is getattr(Tool, method, None)


def _returned_lengths(func) -> set[int] | None:
    """Lengths of the literal tuples ``func`` returns; None if any return is not one."""
    try:
        tree = ast.parse(textwrap.dedent(inspect.getsource(func)))
    except (OSError, TypeError, SyntaxError):
        return None
    top = tree.body[0]
    lengths: set[int] = set()

    def visit(node):
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
                continue  # a nested function's returns are not the pair function's
            if isinstance(child, ast.Return):
                if not isinstance(child.value, ast.Tuple) or \
                        any(isinstance(e, ast.Starred) for e in child.value.elts):
                    lengths.add(-1)
                else:
                    lengths.add(len(child.value.elts))
            visit(child)

    visit(top)
    return None if -1 in lengths or not lengths else lengths


def pair_term_problem(cls) -> str | None:
    """What is wrong with a pair term class's ``pair`` function, or None."""
    func = getattr(cls, "pair", None)
    if func is None:
        return None
    py = getattr(func, "py_func", func)
    try:
        params = list(inspect.signature(py).parameters)
    except (TypeError, ValueError):
        return None
    fixed = len(FIXED_PAIR_ARGUMENTS)
    if len(params) < fixed:
        return (f"pair function {py.__name__}({', '.join(params)}) takes fewer than the "
                f"{fixed} fixed arguments ({', '.join(FIXED_PAIR_ARGUMENTS)})")
    if _declares_statically(cls, "inputs"):
        declared = [v.name for v in cls.reads]
        got = params[fixed:fixed + len(declared)]
        if got != declared:
            return (f"pair function {py.__name__} takes ({', '.join(params[fixed:])}) after "
                    f"the fixed arguments, but the term reads ({', '.join(declared)}): the "
                    "arrays come in the order of `reads`, named as the fields")
        if _declares_statically(cls, "constants") and len(params) != fixed + len(declared):
            return (f"pair function {py.__name__} takes {len(params) - fixed - len(declared)} "
                    "arguments after its inputs, but the term declares no constants "
                    "(define constants())")
    if _declares_statically(cls, "outputs"):
        expected = sum(3 if getattr(v, "is_vector", False) else 1 for v in cls.writes)
        lengths = _returned_lengths(py)
        if lengths is not None and lengths != {expected}:
            shown = " or ".join(str(n) for n in sorted(lengths))
            return (f"pair function {py.__name__} returns {shown} numbers, but the term "
                    f"writes {expected} ({', '.join(v.name for v in cls.writes)}: one per "
                    "scalar field, three per vector field)")
    return None


def default_problem(cls) -> str | None:
    """The first parameter of a tool class whose default fails its own declaration (type,
    choices, check), or None: a default is what a pipeline gets without setting the key."""
    for key, param in cls.parameters().items():
        if param.required:
            continue
        _value, problem = param.convert(param.default)
        if problem:
            return f"key {key!r}: the default {param.default!r} fails its declaration: {problem}"
    return None


def pair_constants_problem(term) -> str | None:
    """A configured pair term whose ``pair`` function does not take its inputs and constants
    after the nine fixed arguments (the fused loop would fail to compile), or None."""
    func = getattr(type(term), "pair", None)
    if func is None:
        return None
    py = getattr(func, "py_func", func)
    try:
        params = inspect.signature(py).parameters.values()
    except (TypeError, ValueError):
        return None
    if any(p.kind in (p.VAR_POSITIONAL, p.VAR_KEYWORD) for p in params):
        return None
    taken = len(params) - len(FIXED_PAIR_ARGUMENTS)
    inputs, constants = len(term.inputs()), len(term.constants())
    if taken != inputs + constants:
        return (f"pair function {py.__name__} takes {taken} arguments after the "
                f"{len(FIXED_PAIR_ARGUMENTS)} fixed ones, but the term passes {inputs} inputs "
                f"and {constants} constants (from constants())")
    return None
