"""The plugin manager: collects tools, kernels and cases from the ``pipesph`` entry points.

pipesph's own tools come through its own entry point (``pipesph = "pipesph.builtins"``),
exactly like a third-party plugin's: the engine imports no tool, case or kernel module.

Contracts are checked at load, each failure one line naming the plugin: a hook
implementation that is not a pipesph hook (a misspelt name, pluggy's ``check_pending``), a
pair function that does not match its term's declarations (:mod:`.contracts`), a tool, case
or kernel name registered by two plugins (both named, with their distributions). A plugin
that fails to import is skipped with a warning naming it and the exception's last line; the
rest of pipesph works. A plugin can be left out by name: ``--disable-plugin NAME`` on the
command line or ``PIPESPH_DISABLE_PLUGINS=a,b`` (entry-point or distribution names).
"""
from __future__ import annotations

import difflib
import os
import sys
import warnings
from dataclasses import dataclass, field
from importlib import metadata

import pluggy

from . import contracts, hookspecs, interrupts
from .errors import PluginError
from .tool import PairTerm, Tool

ENTRY_POINT_GROUP = "pipesph"
DISABLE_ENV = "PIPESPH_DISABLE_PLUGINS"


class PluginWarning(UserWarning):
    """A plugin was skipped (it failed to import)."""


@dataclass
class Registry:
    """Everything the installed plugins registered, by name."""

    tools: dict[str, type[Tool]] = field(default_factory=dict)
    kernels: dict[str, object] = field(default_factory=dict)
    cases: dict[str, type[Tool]] = field(default_factory=dict)
    origin: dict[str, str] = field(default_factory=dict)  # tool/kernel name -> plugin name
    plugins: list[tuple[str, str]] = field(default_factory=list)  # (plugin name, version)
    manager: pluggy.PluginManager | None = None
    disabled: list[tuple[str, str]] = field(default_factory=list)  # (plugin, distribution)
    broken: list[tuple[str, str]] = field(default_factory=list)  # (plugin, why it was skipped)
    distributions: dict[str, str] = field(default_factory=dict)  # plugin -> "dist version"

    def with_tools(self, *classes: type[Tool], plugin: str = "test") -> Registry:
        """A copy with extra tool classes (for tests and embedding)."""
        reg = Registry(dict(self.tools), dict(self.kernels), dict(self.cases), dict(self.origin),
                       list(self.plugins), self.manager, list(self.disabled), list(self.broken),
                       dict(self.distributions))
        for cls in classes:
            reg.tools[cls.name] = cls
            reg.origin[cls.name] = plugin
        return reg

    def tool(self, name: str) -> type[Tool]:
        try:
            return self.tools[name]
        except KeyError:
            raise KeyError(unknown_name_message("tool", name, self.tools)
                           + self.disabled_hint()) from None

    def kernel(self, name: str):
        try:
            return self.kernels[name]
        except KeyError:
            raise KeyError(unknown_name_message("kernel", name, self.kernels)
                           + self.disabled_hint()) from None

    def disabled_hint(self) -> str:
        """Where plugins are left out, the lookup may have failed for that reason: say so."""
        if not self.disabled:
            return ""
        names = ", ".join(sorted({repr(plugin) for plugin, _dist in self.disabled}))
        return f"; left out by --disable-plugin / {DISABLE_ENV}: {names}, which may provide it"


def unknown_name_message(kind: str, name: str, known) -> str:
    close = difflib.get_close_matches(str(name), list(known), n=3, cutoff=0.5)
    hint = f"; did you mean {' or '.join(repr(c) for c in close)}?" if close else ""
    return f"unknown {kind} {name!r}{hint} (`pipesph tools` lists them)"


_CACHE: dict[tuple, Registry] = {}


def disabled_plugins() -> frozenset[str]:
    """Plugin names left out: ``PIPESPH_DISABLE_PLUGINS`` (comma-separated)."""
    text = os.environ.get(DISABLE_ENV, "")
    return frozenset(n.strip() for n in text.split(",") if n.strip())


def disable_plugins(names) -> None:
    """Leave out ``names`` in this process and its children (``--disable-plugin``)."""
    merged = sorted(disabled_plugins() | {str(n) for n in names})
    if merged:
        os.environ[DISABLE_ENV] = ",".join(merged)


def _dist_label(ep) -> tuple[str, str]:
    dist = getattr(ep, "dist", None)
    if dist is None:
        return ep.name, _version(ep.name)
    return dist.metadata["Name"] or ep.name, dist.version


def get_registry(load_entry_points: bool = True, refresh: bool = False,
                 extra: tuple = ()) -> Registry:
    """Build (once) the registry: pipesph's own entry point, plus every other installed
    plugin unless ``load_entry_points`` is false or it is disabled (:func:`disabled_plugins`),
    plus ``extra`` plugin modules (name, module) as if installed (not cached; see
    :func:`pipesph.testing.use_plugin`)."""
    interrupts.watch_compilation()  # before any plugin imports numba: a signal while numba
    # compiles (a plugin's eager signatures, a kernel called by a check) must not raise in it
    off = disabled_plugins()
    key = (load_entry_points, off)
    if not refresh and not extra and key in _CACHE:
        return _CACHE[key]
    if "pipesph" in off:
        raise PluginError("pipesph's own plugin cannot be disabled (--disable-plugin / "
                          f"{DISABLE_ENV} name 'pipesph')")
    pm = pluggy.PluginManager("pipesph")
    pm.add_hookspecs(hookspecs)
    if os.environ.get("PIPESPH_TRACE_HOOKS"):  # pluggy's own tracing of every hook call
        pm.trace.root.setwriter(lambda msg: sys.stderr.write(msg))
        pm.enable_tracing()
    reg = Registry(manager=pm)
    points = _entry_points()
    if not any(ep.name == "pipesph" for ep in points):
        raise PluginError("pipesph's own entry point (group 'pipesph', name 'pipesph') is "
                          "missing: install the package (pip install -e .) rather than "
                          "running it from a source folder")
    known = {ep.name for ep in points} | {_dist_label(ep)[0] for ep in points}
    for name in sorted(off - known):
        close = difflib.get_close_matches(name, sorted(known), n=1)
        hint = f"; did you mean {close[0]!r}?" if close else " (`pipesph plugins` lists them)"
        warnings.warn(f"--disable-plugin {name!r}: no such plugin{hint}", PluginWarning,
                      stacklevel=2)
    for ep in points:
        if ep.name != "pipesph" and not load_entry_points:
            continue
        dist, version = _dist_label(ep)
        if ep.name in off or dist in off:
            reg.disabled.append((ep.name, dist))
            continue
        try:
            module = ep.load()
        except Exception as exc:  # noqa: BLE001 - a plugin that fails to import is skipped
            interrupts.reraise_wrapped(exc)  # a signal stays a signal
            if ep.name == "pipesph":
                raise
            last = f"{type(exc).__name__}: {exc}".strip().splitlines()[-1]
            why = f"failed to import ({ep.value}): {last}"
            reg.broken.append((ep.name, why))
            warnings.warn(f"plugin {ep.name!r} ({dist} {version}) {why}; skipped",
                          PluginWarning, stacklevel=2)
            continue
        try:
            pm.register(module, name=ep.name)
        except Exception as exc:  # noqa: BLE001 - any plugin failure becomes a clear error
            raise PluginError(f"plugin {ep.name!r} ({ep.value}) failed to register: "
                              f"{type(exc).__name__}: {exc}") from exc
        reg.plugins.append((ep.name, version))
        reg.distributions[ep.name] = f"{dist} {version}"
    for name, module in extra:
        pm.register(module, name=name)
        reg.plugins.append((name, getattr(module, "__version__", "unknown")))
    _check_hooks(pm)
    _collect(reg, pm)
    if extra:
        return reg
    _CACHE[key] = reg
    return reg


def _check_hooks(pm) -> None:
    """Every hook implementation must implement a pipesph hook (a misspelt name is an error)."""
    try:
        pm.check_pending()
    except pluggy.PluginValidationError as exc:
        plugin = pm.get_name(exc.plugin) if exc.plugin is not None else "?"
        names = [n for n in dir(exc.plugin) if n.startswith("pipesph_")] if exc.plugin else []
        spec = {n for n in dir(hookspecs) if n.startswith("pipesph_")}
        unknown = [n for n in names if n not in spec]
        hook = unknown[0] if unknown else "?"
        close = difflib.get_close_matches(hook, sorted(spec), n=1)
        hint = f"; did you mean {close[0]!r}?" if close else ""
        raise PluginError(f"plugin {plugin!r}: {hook!r} is not a pipesph hook{hint} "
                          f"(hooks: {', '.join(sorted(spec))}; leave the plugin out with "
                          f"--disable-plugin {plugin})") from None


def _entry_points():
    """The group's entry points, pipesph's own first, the others by name."""
    points = {ep.name: ep for ep in metadata.entry_points(group=ENTRY_POINT_GROUP)}
    return sorted(points.values(), key=lambda e: (e.name != "pipesph", e.name))


def _version(dist: str) -> str:
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        from .. import __version__

        return __version__


def _call(pm, hook_name: str):
    """Call a register hook plugin by plugin (through pluggy, so PIPESPH_TRACE_HOOKS traces
    it), so that every item and every failure names its plugin."""
    hook = getattr(pm.hook, hook_name)
    results = []
    plugins = pm.get_plugins()
    for impl in hook.get_hookimpls():  # registration order
        others = [p for p in plugins if p is not impl.plugin]
        caller = pm.subset_hook_caller(hook_name, remove_plugins=others)
        try:
            answers = caller()
        except Exception as exc:  # noqa: BLE001
            interrupts.reraise_wrapped(exc)  # a signal stays a signal
            raise PluginError(f"plugin {impl.plugin_name!r} raised in {hook_name}: "
                              f"{type(exc).__name__}: {exc}{_leave_out(impl.plugin_name)}"
                              ) from exc
        for items in answers:
            if items is None:
                continue
            if not isinstance(items, (list, tuple)):
                raise PluginError(f"plugin {impl.plugin_name!r}: {hook_name} must return a "
                                  f"list, got {type(items).__name__}"
                                  f"{_leave_out(impl.plugin_name)}")
            results.extend((impl.plugin_name, item) for item in items)
    return results


def _collect(reg: Registry, pm) -> None:
    for plugin, cls in _call(pm, "pipesph_register_tools") + _call(pm, "pipesph_register_cases"):
        if not (isinstance(cls, type) and issubclass(cls, Tool)) or not cls.name:
            raise PluginError(f"plugin {plugin!r} registered {cls!r}, which is not a Tool "
                              f"subclass with a name{_leave_out(plugin)}")
        known = reg.tools.get(cls.name)
        if known is not None and known is not cls:
            raise PluginError(f"{'case' if cls.creates_particles else 'tool'} name "
                              f"{cls.name!r} registered twice: by {_who(reg, reg.origin[cls.name])} "
                              f"and by {_who(reg, plugin)} (leave one out with "
                              f"--disable-plugin NAME)")
        problem = contracts.pair_term_problem(cls) if issubclass(cls, PairTerm) else None
        if problem:
            raise PluginError(f"plugin {plugin!r}, term {cls.name!r}: {problem}"
                              f"{_leave_out(plugin)}")
        problem = contracts.default_problem(cls)
        if problem:
            raise PluginError(f"plugin {plugin!r}, tool {cls.name!r}: {problem}"
                              f"{_leave_out(plugin)}")
        reg.tools[cls.name] = cls
        reg.origin[cls.name] = plugin
        if cls.creates_particles:
            reg.cases[cls.name] = cls
    for plugin, kernel in _call(pm, "pipesph_register_kernels"):
        name = getattr(kernel, "name", None)
        if not name:
            raise PluginError(f"plugin {plugin!r} registered a kernel without a name")
        if name in reg.kernels and reg.kernels[name] is not kernel:
            raise PluginError(f"kernel name {name!r} registered twice: by "
                              f"{_who(reg, reg.origin['kernel:' + name])} and by "
                              f"{_who(reg, plugin)} (leave one out with --disable-plugin NAME)")
        reg.kernels[name] = kernel
        reg.origin["kernel:" + name] = plugin


def _leave_out(plugin: str) -> str:
    return f" (leave the plugin out with --disable-plugin {plugin})"


def _who(reg: Registry, plugin: str) -> str:
    dist = reg.distributions.get(plugin)
    return f"plugin {plugin!r} (distribution {dist})" if dist else f"plugin {plugin!r}"
