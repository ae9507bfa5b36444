"""The plugin manager: collects tools, kernels and cases from built-ins and entry points."""
from __future__ import annotations

import difflib
import os
import sys
from dataclasses import dataclass, field
from importlib import metadata

import pluggy

from . import hookspecs
from .errors import PluginError
from .tool import Tool

ENTRY_POINT_GROUP = "pipesph"


@dataclass
class Registry:
    """Everything the installed plugins registered, by name."""

    tools: dict[str, type[Tool]] = field(default_factory=dict)
    kernels: dict[str, object] = field(default_factory=dict)
    cases: dict[str, type[Tool]] = field(default_factory=dict)
    origin: dict[str, str] = field(default_factory=dict)  # tool/kernel name -> plugin name
    plugins: list[tuple[str, str]] = field(default_factory=list)  # (plugin name, version)
    manager: pluggy.PluginManager | None = None

    def with_tools(self, *classes: type[Tool], plugin: str = "test") -> "Registry":
        """A copy with extra tool classes (for tests and embedding)."""
        reg = Registry(dict(self.tools), dict(self.kernels), dict(self.cases), dict(self.origin),
                       list(self.plugins), self.manager)
        for cls in classes:
            reg.tools[cls.name] = cls
            reg.origin[cls.name] = plugin
        return reg

    def tool(self, name: str) -> type[Tool]:
        try:
            return self.tools[name]
        except KeyError:
            raise KeyError(unknown_name_message("tool", name, self.tools)) from None

    def kernel(self, name: str):
        try:
            return self.kernels[name]
        except KeyError:
            raise KeyError(unknown_name_message("kernel", name, self.kernels)) from None


def unknown_name_message(kind: str, name: str, known) -> str:
    close = difflib.get_close_matches(str(name), list(known), n=3, cutoff=0.5)
    hint = f"; did you mean {' or '.join(repr(c) for c in close)}?" if close else ""
    return f"unknown {kind} {name!r}{hint} (`pipesph tools` lists them)"


_CACHE: dict[bool, Registry] = {}


def get_registry(load_entry_points: bool = True, refresh: bool = False) -> Registry:
    """Build (once) the registry of built-ins plus installed plugins."""
    if not refresh and load_entry_points in _CACHE:
        return _CACHE[load_entry_points]
    pm = pluggy.PluginManager("pipesph")
    pm.add_hookspecs(hookspecs)
    from .. import builtins

    pm.register(builtins, name="pipesph")
    reg = Registry(manager=pm)
    reg.plugins.append(("pipesph", _version("pipesph")))
    if load_entry_points:
        for ep in _entry_points():
            try:
                module = ep.load()
                pm.register(module, name=ep.name)
            except Exception as exc:  # noqa: BLE001 - any plugin failure becomes a clear error
                raise PluginError(f"plugin {ep.name!r} ({ep.value}) failed to load: "
                                  f"{type(exc).__name__}: {exc}") from exc
            dist = getattr(ep, "dist", None)
            reg.plugins.append((ep.name, dist.version if dist is not None else "unknown"))
    if os.environ.get("PIPESPH_TRACE_HOOKS"):
        pm.trace.root.setwriter(lambda msg: sys.stderr.write(msg))
        pm.enable_tracing()
    _collect(reg, pm)
    _CACHE[load_entry_points] = reg
    return reg


def _entry_points():
    return sorted(metadata.entry_points(group=ENTRY_POINT_GROUP), key=lambda e: e.name)


def _version(dist: str) -> str:
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        from .. import __version__

        return __version__


def _call(pm, hook_name: str):
    """Call a register hook plugin by plugin, so a failure names its plugin."""
    hook = getattr(pm.hook, hook_name)
    results = []
    for impl in reversed(hook.get_hookimpls()):
        try:
            items = impl.function()
        except Exception as exc:  # noqa: BLE001
            raise PluginError(f"plugin {impl.plugin_name!r} raised in {hook_name}: "
                              f"{type(exc).__name__}: {exc}") from exc
        if items is None:
            continue
        if not isinstance(items, (list, tuple)):
            raise PluginError(f"plugin {impl.plugin_name!r}: {hook_name} must return a list, "
                              f"got {type(items).__name__}")
        results.extend((impl.plugin_name, item) for item in items)
    return results


def _collect(reg: Registry, pm) -> None:
    for plugin, cls in _call(pm, "pipesph_register_tools") + _call(pm, "pipesph_register_cases"):
        if not (isinstance(cls, type) and issubclass(cls, Tool)) or not cls.name:
            raise PluginError(f"plugin {plugin!r} registered {cls!r}, which is not a Tool "
                              "subclass with a name")
        known = reg.tools.get(cls.name)
        if known is not None and known is not cls:
            raise PluginError(f"tool name {cls.name!r} registered twice: by "
                              f"{reg.origin[cls.name]!r} and by {plugin!r}")
        reg.tools[cls.name] = cls
        reg.origin[cls.name] = plugin
        if cls.creates_particles:
            reg.cases[cls.name] = cls
    for plugin, kernel in _call(pm, "pipesph_register_kernels"):
        name = getattr(kernel, "name", None)
        if not name:
            raise PluginError(f"plugin {plugin!r} registered a kernel without a name")
        if name in reg.kernels and reg.kernels[name] is not kernel:
            raise PluginError(f"kernel {name!r} registered twice (second by {plugin!r})")
        reg.kernels[name] = kernel
        reg.origin["kernel:" + name] = plugin
