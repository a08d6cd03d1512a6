"""JSON result files shared by every identification procedure: one place
that writes them and reads them back with errors naming the file."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from .errors import ResultFileError


def save_json(data: dict[str, Any], path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=2) + "\n")
    return path


def read_json(path: str | Path, what: str, *, format: str | None = None, version: int | None = None) -> dict:
    """The JSON object in ``path``; ResultFileError naming the file if it
    cannot be read, or (when given) its format/version differ."""
    path = Path(path)
    try:
        d = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise ResultFileError(f"{path}: cannot read {what}: {e}") from None
    if format is not None and (d.get("format") != format or d.get("version") != version):
        raise ResultFileError(f"{path}: field 'format'/'version' is {d.get('format')!r}/{d.get('version')!r}, "
                              f"expected {format!r}/{version}")
    return d


def save_figure(fig, path: str | Path, dpi: int = 110) -> Path:
    """Write a matplotlib figure (creating its folder) and close it."""
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path
