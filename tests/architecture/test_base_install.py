"""The base install (issue 13, item 2): ``pip install wam-testbed`` alone gives
a lab PC the drivers, the wire protocols, the controller core and ``wamd``,
without MuJoCo, Gymnasium, Rerun, the database's drivers, pyarrow or torch.
This tree is built as a wheel and installed, with its base dependencies only,
into a fresh virtual environment."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
EXTRAS_ONLY = ("mujoco", "gymnasium", "rerun", "sqlalchemy", "psycopg", "pyarrow", "torch", "stable_baselines3",
               "matplotlib")

pytestmark = [pytest.mark.processes, pytest.mark.timeout(900)]


def _run(*argv, **kw) -> subprocess.CompletedProcess:
    out = subprocess.run([str(a) for a in argv], capture_output=True, text=True, **kw)
    assert out.returncode == 0, f"{' '.join(map(str, argv))}:\n{out.stdout}\n{out.stderr}"
    return out


@pytest.fixture(scope="module")
def venv(tmp_path_factory) -> Iterator[Path]:
    d = tmp_path_factory.mktemp("base-install")
    # the wheel from this tree (the C++ core's build directory is reused: seconds)
    _run(sys.executable, "-m", "pip", "wheel", "-q", "--disable-pip-version-check", "--no-build-isolation",
         "--no-deps", "-w", d / "dist", ROOT, timeout=600)
    (wheel,) = (d / "dist").glob("wam_testbed-*.whl")
    _run(sys.executable, "-m", "venv", d / "venv", timeout=120)
    _run(d / "venv/bin/python", "-m", "pip", "install", "-q", "--disable-pip-version-check", wheel, timeout=600)
    yield d / "venv"
    shutil.rmtree(d, ignore_errors=True)   # its 0.6 GB: pytest keeps its temporary directories for three runs


def test_every_driver_module_imports_without_the_extras(venv):
    script = """
import importlib, importlib.util, json, pkgutil, sys
import wam_bridge
names = sorted(m.name for m in pkgutil.walk_packages(wam_bridge.__path__, "wam_bridge."))
for n in names:
    importlib.import_module(n)
import wamctl
print(json.dumps({"modules": names, "installed": [x for x in %r if importlib.util.find_spec(x)],
                  "loaded": sorted(x for x in sys.modules if x.split(".")[0] in %r)}))
""" % (EXTRAS_ONLY, EXTRAS_ONLY)
    got = json.loads(_run(venv / "bin/python", "-c", script, cwd=venv, timeout=120).stdout)
    ours = sorted(str(p.relative_to(ROOT / "bridge").with_suffix("")).replace("/", ".")
                  for p in (ROOT / "bridge/wam_bridge").rglob("*.py") if p.name != "__init__.py")
    assert set(ours) <= set(got["modules"])       # every driver module of the tree, imported
    assert got["installed"] == [] and got["loaded"] == []


def test_the_wam_command_offers_the_drivers_and_names_the_extras_it_lacks(venv):
    out = _run(venv / "bin/wam", "--help", cwd=venv, timeout=120).stdout
    for command in ("wamd", "udp-monitor", "hand", "hand-can", "natnet-listen", "calibrate"):
        assert f"    {command} " in out or f"    {command}\n" in out, command
    assert "demo" not in out.split("not installed here")[0]
    assert "pip install 'wam-testbed[sim]'" in out and "pip install 'wam-testbed[db]'" in out
    assert "pip install 'wam-testbed[lab]'" in out


def test_wamd_is_installed_and_loads_no_simulator(venv):
    out = _run(venv / "bin/wam", "wamd", "--help", cwd=venv, timeout=120).stdout
    assert "--can" in out and "--rate" in out
    (wamd,) = venv.glob("lib/python*/site-packages/wamctl/bin/wamd")
    if shutil.which("ldd"):
        libs = _run("ldd", wamd, timeout=60).stdout
        assert "libpinocchio" in libs and "mujoco" not in libs and "not found" not in libs
