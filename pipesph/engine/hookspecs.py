"""Plugin hooks of pipesph.

Every hook is named ``pipesph_*``; ``register_*`` hooks take no arguments and return a list,
which the registry concatenates over all plugins. Built-in tools, kernels and cases are
registered through these same hooks (``pipesph.builtins``). A third-party package exposes a
module implementing any of them under the ``pipesph`` entry-point group::

    [project.entry-points.pipesph]
    deltasph = "pipesph_deltasph.plugin"

and decorates its functions with :data:`pipesph.hookimpl`. Set ``PIPESPH_TRACE_HOOKS=1`` to
print every hook call.
"""
from __future__ import annotations

import pluggy

hookspec = pluggy.HookspecMarker("pipesph")
hookimpl = pluggy.HookimplMarker("pipesph")


@hookspec
def pipesph_register_tools():
    """Return a list of :class:`pipesph.engine.tool.Tool` subclasses.

    Each class's ``name`` becomes usable as ``tool = "<name>"`` in a pipeline. Pair terms
    (:class:`~pipesph.engine.tool.PairTerm`) are tools too and are used inside an
    interaction group. Names must be unique over all plugins.

    .. versionadded:: 0.1
    """


@hookspec
def pipesph_register_kernels():
    """Return a list of :class:`pipesph.physics.kernels.SmoothingKernel` objects.

    A kernel's ``name`` is what the ``kernel`` parameter of a pipeline selects. Its ``f`` and
    ``g`` must be module-level numba functions (the fused neighbour loop imports them).

    .. versionadded:: 0.1
    """


@hookspec
def pipesph_register_cases():
    """Return a list of case tools: Tool subclasses with ``creates_particles = True``.

    Cases are registered as tools as well (use them as ``tool = "<name>"``); this hook also
    lists them under ``pipesph tools --cases``.

    .. versionadded:: 0.1
    """
