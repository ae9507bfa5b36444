"""pipesph: weakly-compressible SPH as declarative, plugin-based pipelines.

Public names for plugin authors: :data:`hookimpl`, :class:`Tool`, :class:`Block`,
:class:`PairTerm`, :class:`Param`, :class:`Field`, :class:`Scalar`, :func:`vector`.
"""
from .engine.hookspecs import hookimpl
from .engine.params import Param
from .engine.tool import Block, PairTerm, Tool
from .engine.variables import Field, Resource, Scalar, vector

__version__ = "0.1.0"

__all__ = ["hookimpl", "Param", "Tool", "Block", "PairTerm", "Field", "Scalar", "Resource",
           "vector", "__version__"]
