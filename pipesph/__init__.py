"""pipesph: weakly-compressible SPH as declarative, plugin-based pipelines.

The public API for plugin authors (a plugin imports nothing else from pipesph; see
``docs/plugins.md``):

* tools: :class:`Tool`, :class:`Block`, :class:`PairTerm`, :func:`walk`;
* declarations: :class:`Field`, :class:`Scalar`, :class:`Resource`, :func:`vector`,
  :func:`std` (a standard variable by name; tools may also name them as strings);
* parameters: :class:`Param` and its checks :func:`positive`, :func:`non_negative`,
  :func:`at_least`, :func:`in_range`;
* cases: :class:`Case`, :class:`ParticleSet`, :func:`lattice`, :class:`Box`;
* kernels: :class:`SmoothingKernel`;
* plugins: :data:`hookimpl`; errors: :class:`PipelineError`, :class:`SimulationDiverged`;
* testing helpers: the module :mod:`pipesph.testing` (``from pipesph import testing``);
* running: :func:`run`, :func:`load`, :func:`resume` (what the command line calls), and
  :func:`open_sweep` (the results of ``pipesph sweep``).
"""
from importlib import import_module as _import_module

from .engine.errors import PipelineError, SimulationDiverged
from .engine.hookspecs import hookimpl

__version__ = "0.2.0"

__all__ = ["hookimpl", "Tool", "Block", "PairTerm", "walk", "Field", "Scalar", "Resource",
           "vector", "std", "Param", "positive", "non_negative", "at_least", "in_range",
           "Case", "ParticleSet", "lattice", "Box", "SmoothingKernel", "PipelineError",
           "SimulationDiverged", "testing", "run", "load", "resume", "open_sweep", "__version__"]

_LAZY = {"std": ("pipesph.engine.standard", "std"), "Box": ("pipesph.engine.state", "Box"),
         **{name: ("pipesph.engine.tool", name) for name in ("Block", "PairTerm", "Tool", "walk")},
         **{name: ("pipesph.engine.tool_parameters", name)
            for name in ("Param", "at_least", "in_range", "non_negative", "positive")},
         **{name: ("pipesph.engine.variables", name)
            for name in ("Field", "Resource", "Scalar", "vector")},
         "Case": ("pipesph.cases.base", "Case"), "ParticleSet": ("pipesph.cases.base", "ParticleSet"),
         "lattice": ("pipesph.cases.base", "lattice"),
         "SmoothingKernel": ("pipesph.physics.kernels", "SmoothingKernel"),
         "testing": ("pipesph.testing", None),
         "run": ("pipesph.api", "run"), "load": ("pipesph.api", "load"),
         "resume": ("pipesph.api", "resume"), "open_sweep": ("pipesph.sweep", "open_sweep")}


def __getattr__(name):
    """Everything but the errors and the hook marker loads on first use, so that ``import
    pipesph`` (and the command line, which installs its signal handlers first) imports
    neither numpy nor numba."""
    if name in _LAZY:
        module, attr = _LAZY[name]
        mod = _import_module(module)
        return mod if attr is None else getattr(mod, attr)
    raise AttributeError(f"module 'pipesph' has no attribute {name!r}")
