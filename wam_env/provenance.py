"""Which software recorded an experiment: the package's version and, in a
source checkout, its git revision (``+dirty`` when the tree has changes),
so a recorded episode names the code that produced it (issue 14, item 1)."""

from __future__ import annotations

import functools
import importlib.metadata
import subprocess
from pathlib import Path

PACKAGE = "wam-testbed"
_ROOT = Path(__file__).resolve().parent.parent


@functools.cache
def software() -> dict[str, str | None]:
    """``{"package", "version", "git_revision"}``; ``git_revision`` is None
    outside a git checkout (an installed wheel)."""
    try:
        version: str | None = importlib.metadata.version(PACKAGE)
    except importlib.metadata.PackageNotFoundError:
        version = None
    return {"package": PACKAGE, "version": version, "git_revision": _git_revision(_ROOT)}


def _git_revision(root: Path) -> str | None:
    if not (root / ".git").exists():
        return None
    try:
        out = subprocess.run(["git", "-C", str(root), "describe", "--always", "--dirty", "--abbrev=40"],
                             capture_output=True, text=True, timeout=10, check=True).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return out.replace("-dirty", "+dirty") or None
