"""The project's requirements from pyproject.toml, one per line: the base
dependencies and those of the extras named (``wam-testbed[...]`` references
expanded). The Makefile installs them while the C++ core compiles, beside
``pip install --no-deps -e .``.

    python scripts/requirements.py all test
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

try:
    import tomllib
except ImportError:                      # Python 3.10: pip's own copy, before anything is installed
    from pip._vendor import tomli as tomllib

PYPROJECT = Path(__file__).resolve().parent.parent / "pyproject.toml"


def requirements(extras: list[str], pyproject: Path = PYPROJECT) -> list[str]:
    """The base dependencies and the extras' (self-references expanded), in order, once each."""
    project = tomllib.loads(pyproject.read_text())["project"]
    optional = project.get("optional-dependencies", {})
    name = project["name"]
    out: dict[str, None] = dict.fromkeys(project.get("dependencies", []))
    seen: set[str] = set()

    def add(extra: str) -> None:
        if extra in seen:
            return
        if extra not in optional:
            raise SystemExit(f"requirements.py: no extra {extra!r} in {pyproject} (it has {', '.join(optional)})")
        seen.add(extra)
        for req in optional[extra]:
            m = re.fullmatch(rf"{re.escape(name)}\[([^\]]+)\]", req.strip())
            if m:
                for e in m.group(1).split(","):
                    add(e.strip())
            else:
                out.setdefault(req)

    for e in extras:
        add(e)
    return list(out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("extras", nargs="*", help="extras to include (default: none, the base install)")
    args = ap.parse_args(argv)
    print("\n".join(requirements(args.extras)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
