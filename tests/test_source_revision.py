"""run.json's ``versions.source``: the git commit a run ran from."""
import subprocess
from pathlib import Path

from pipesph.execution import summary

ROOT = Path(__file__).resolve().parents[1]


def git_head():
    try:
        return subprocess.run(["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True,
                              text=True, check=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return ""


def test_source_is_the_checkouts_commit():
    summary.source_revision.cache_clear()
    head = git_head()
    source = summary.versions().get("source", "")
    if head:
        assert source.split("+")[0] == head
        assert source in (head, head + "+dirty")
    else:                       # not a checkout: no key, not an empty or made-up one
        assert "source" not in summary.versions()


def test_no_git_means_no_source_key(monkeypatch):
    def no_git(*args, **kwargs):
        raise FileNotFoundError("git")
    monkeypatch.setattr(summary.subprocess, "run", no_git)
    summary.source_revision.cache_clear()
    try:
        assert summary.source_revision() == ""
        assert "source" not in summary.versions()
    finally:
        summary.source_revision.cache_clear()
