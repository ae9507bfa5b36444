"""Text views of a composed pipeline for ``pipesph check --show`` and ``pipesph pipelines``."""
from __future__ import annotations

from .engine.build import Pipeline
from .engine.tool import Block, Sequence


def _label(tool) -> str:
    if isinstance(tool, Sequence) and getattr(tool, "use", None):
        return f"use {tool.use}"
    return tool.name


def pipeline_tree(pipeline: Pipeline) -> str:
    """The built tree, one tool a line: id, tool name (or ``use BLOCK``), source file."""
    doc = pipeline.document
    lines = [f"pipeline {doc['pipeline'].get('name', '?')!r} from {doc['leaf']}"]
    lines.append("files, in the order applied: " + ", ".join(doc["sources"]))
    if doc.get("modifiers"):
        lines.append("modifiers: " + ", ".join(doc["modifiers"]))
    rows = []

    def visit(tool, depth, skipped=()):
        short = tool.id.rsplit(".", 1)[-1]
        label = _label(tool) + (" (skipped here: unused)" if tool.id in skipped else "")
        rows.append(("  " * depth + short, label, getattr(tool, "source", "")))
        if isinstance(tool, Block):
            inner = tool.skipped_terms() if hasattr(tool, "skipped_terms") else ()
            for child in tool.body:
                visit(child, depth + 1, inner)

    for tool in pipeline.root.body:
        visit(tool, 0)
    width_id = max(len(r[0]) for r in rows) + 2
    width_tool = max(len(r[1]) for r in rows) + 2
    lines.append("")
    lines.append(f"{'id':{width_id}s}{'tool':{width_tool}s}source")
    lines += [f"{a:{width_id}s}{b:{width_tool}s}{c}" for a, b, c in rows]
    if any("(skipped here" in r[1] for r in rows):
        lines.append("")
        lines.append("skipped here: no tool reads the term's outputs before they are written "
                     "again ([pipeline] skip_unused_terms = false evaluates every term)")
    overridden = doc.get("overridden", [])
    if overridden:
        lines.append("")
        lines.append("overrides (key: earlier file -> file that decides):")
        for key, old, new in dict.fromkeys(map(tuple, overridden)):
            lines.append(f"  {key}: {old} -> {new}")
    return "\n".join(lines)


def list_pipelines() -> str:
    """Every installed pipeline file with its description, grouped by package."""
    from .engine.references import pipeline_files, pipeline_packages

    lines = []
    for module in pipeline_packages():
        rows = pipeline_files(module)
        lines.append(f"{module} ({len(rows)} files)")
        width = max((len(ref) for ref, _ in rows), default=0) + 2
        lines += [f"  {ref:{width}s}{desc}" for ref, desc in rows]
        lines.append("")
    lines.append("Run one with `pipesph run REF`; add a modifier with `--with REF`; run a sweep "
                 "with `pipesph sweep REF`.")
    return "\n".join(lines)
