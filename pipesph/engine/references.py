"""Where pipeline files live: plain paths and ``MODULE:PATH`` references to installed packages.

A package ships pipeline files in its folder ``pipelines`` (``pipesph/pipelines`` for the
core, ``pipesph_deltasph/pipelines`` for the example plugin). ``MODULE:PATH`` names the file
``PATH`` under that folder, from any working directory and for any kind of install (editable
or wheel): ``pipesph:common/wcsph.toml``, ``pipesph_deltasph:deltasph.toml``.
A plain path is relative to the current directory (on the command line) or to the file that
names it (``extend``, ``modifiers``).
"""
from __future__ import annotations

import importlib.util
import re
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path

from .errors import PipelineError

_REFERENCE = re.compile(r"^(?P<module>[A-Za-z_][A-Za-z0-9_]*(?:\.[A-Za-z_][A-Za-z0-9_]*)*):"
                        r"(?P<path>[^:]+)$")


@dataclass(frozen=True)
class Source:
    """A pipeline file: its real path and the name messages show (a reference or the path)."""

    path: Path
    display: str
    module: str | None = None  # the package of a ``MODULE:PATH`` file
    root: Path | None = None   # that package's pipelines folder

    @property
    def key(self) -> str:
        """Identity of the file (one file is merged once however often it is named)."""
        return str(self.path.resolve())

    def relative(self, name: str) -> Source:
        """The file ``name`` as written inside this one (a reference or a relative path)."""
        if is_reference(name):
            return resolve_reference(name)
        path = self.path.parent / name
        if self.root is not None:
            try:
                rel = path.resolve().relative_to(self.root.resolve())
                return Source(path, f"{self.module}:{rel.as_posix()}", self.module, self.root)
            except ValueError:
                pass
        return Source(path, str(path))


def is_reference(text: str) -> bool:
    """``MODULE:PATH`` (a dotted module name of two or more characters, a colon, a path)."""
    m = _REFERENCE.match(text)
    return bool(m) and len(m.group("module")) > 1


def source_of(name: str | Path) -> Source:
    """The file named on the command line (or in Python): a reference or a path."""
    text = str(name)
    if is_reference(text):
        return resolve_reference(text)
    return Source(Path(text), text)


def package_root(module: str) -> Path:
    """The ``pipelines`` folder of an importable package; PipelineError if it ships none."""
    try:
        sub = importlib.util.find_spec(f"{module}.pipelines")
    except (ImportError, ValueError):
        sub = None
    if sub is not None and sub.submodule_search_locations:
        return Path(list(sub.submodule_search_locations)[0])
    try:
        spec = importlib.util.find_spec(module)
    except (ImportError, ValueError):
        spec = None
    if spec is None:
        close = close_packages(module)
        hint = f"did you mean {' or '.join(repr(c) for c in close)}? " if close else ""
        raise PipelineError(f"no installed package named {module!r} ({hint}is the plugin "
                            "installed? `pipesph plugins` lists them)", key=module)
    if spec.submodule_search_locations:
        folder = Path(list(spec.submodule_search_locations)[0]) / "pipelines"
        if folder.is_dir():
            return folder
    raise PipelineError(f"package {module!r} ships no pipeline files (expected a folder "
                        f"'pipelines' inside it)", key=module)


def resolve_reference(text: str) -> Source:
    m = _REFERENCE.match(text)
    module, rel = m.group("module"), m.group("path")
    root = package_root(module)
    path = root / rel
    if ".." in Path(rel).parts:
        raise PipelineError(f"a reference stays inside its package; got {text!r}", key=text)
    return Source(path, text, module, root)


def pipeline_packages() -> list[str]:
    """Installed packages that ship pipeline files: pipesph and every plugin's package."""
    names = ["pipesph"]
    for ep in metadata.entry_points(group="pipesph"):
        top = ep.value.split(":")[0].split(".")[0]
        if top not in names:
            names.append(top)
    found = []
    for name in names:
        try:
            package_root(name)
        except PipelineError:
            continue
        found.append(name)
    return found


def pipeline_files(module: str) -> list[tuple[str, str]]:
    """(reference, one-line description) of every pipeline file a package ships, sorted."""
    root = package_root(module)
    rows = []
    for path in sorted(root.rglob("*.toml")):
        rel = path.relative_to(root).as_posix()
        rows.append((f"{module}:{rel}", describe_file(path)))
    return rows


def describe_file(path: Path) -> str:
    """``pipeline.description`` (``sweep.description`` for a sweep file, marked "sweep:"),
    else the first comment line, else ''."""
    import tomllib

    text = path.read_text(errors="replace")
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError:
        raw = {}
    sweep = raw.get("sweep")
    header = sweep if isinstance(sweep, dict) else raw.get("pipeline", {})
    mark = "sweep: " if isinstance(sweep, dict) else ""
    if isinstance(header, dict) and isinstance(header.get("description"), str):
        return mark + header["description"]
    if mark:
        for line in text.splitlines():
            if line.startswith("#"):
                return mark + line.lstrip("#").strip()
        return mark.strip()
    for line in text.splitlines():
        if line.startswith("#"):
            return line.lstrip("#").strip()
        if line.strip():
            break
    return ""


def close_matches(name: str, n: int = 2) -> list[str]:
    """Pipeline files whose name is close to ``name`` (a path or ``MODULE:PATH`` that does
    not exist), for "did you mean": the files of the named package, or the TOML files in
    the path's folder and below it (two levels)."""
    import difflib

    text = str(name)
    if is_reference(text):
        module = _REFERENCE.match(text).group("module")
        try:
            candidates = [ref for ref, _ in pipeline_files(module)]
        except PipelineError:
            return []
    else:
        folder = Path(text).parent
        candidates = []
        for pattern in ("*.toml", "*/*.toml", "*/*/*.toml"):
            try:
                candidates += [str(p) if str(folder) != "." else p.as_posix()
                               for p in sorted(folder.glob(pattern))]
            except OSError:
                break
        candidates = [c[2:] if c.startswith("./") else c for c in candidates]
    return difflib.get_close_matches(text, candidates, n=n, cutoff=0.6)


def close_packages(module: str) -> list[str]:
    """Installed packages shipping pipeline files whose name is close to ``module``."""
    import difflib

    return difflib.get_close_matches(module, pipeline_packages(), n=2, cutoff=0.6)
