"""One exception root per package (issue 13, item 5), as libfranka's
``exception.h``: ``except BridgeError`` catches every driver error, ``except
WamEnvError`` every environment and procedure error, and no two exception
classes of the project share a name (a reader never wonders which
``TrackingError`` was raised)."""

from __future__ import annotations

import importlib
import inspect
import pkgutil
from collections import defaultdict

import pytest

import wamctl

ROOTS = {
    "wam_description": "wam_description.DescriptionError",
    "wamctl": "wamctl.CommandRefused",
    "wam_bridge": "wam_bridge.errors.BridgeError",
    "wam_lab": "wam_lab.errors.LabError",
    "wam_env": "wam_env.errors.WamEnvError",
    "wam_gad": "wam_gad.errors.GADError",
}


def _exceptions() -> dict[str, list[type]]:
    """Every public exception class defined in each package, by package."""
    found = defaultdict(list)
    for pkg in ROOTS:
        top = importlib.import_module(pkg)
        names = [pkg] + [m.name for m in pkgutil.walk_packages(top.__path__, pkg + ".")]
        for name in names:
            mod = importlib.import_module(name)
            for attr, obj in vars(mod).items():
                if (inspect.isclass(obj) and issubclass(obj, BaseException) and not attr.startswith("_")
                        and obj.__module__.split(".")[0] in (pkg, f"_{pkg}") and obj not in found[pkg]):
                    found[pkg].append(obj)
    return found


EXCEPTIONS = _exceptions()


def _root(pkg: str) -> type:
    module, _, name = ROOTS[pkg].rpartition(".")
    return getattr(importlib.import_module(module), name)


@pytest.mark.parametrize("pkg", sorted(ROOTS))
def test_every_exception_of_a_package_derives_from_its_root(pkg):
    root = _root(pkg)
    strays = sorted(f"{e.__module__}.{e.__qualname__}" for e in EXCEPTIONS[pkg] if not issubclass(e, root))
    assert not strays, f"not below {ROOTS[pkg]}: {strays}"


def test_no_two_exception_classes_share_a_name():
    by_name = defaultdict(set)
    for classes in EXCEPTIONS.values():
        for e in classes:
            by_name[e.__name__].add(f"{e.__module__}.{e.__qualname__}")
    assert {n: sorted(w) for n, w in by_name.items() if len(w) > 1} == {}


def test_a_driver_error_of_any_part_is_a_bridge_error():
    from wam_bridge.errors import BridgeError
    from wam_bridge.hand.errors import HandTimeoutError
    from wam_bridge.tracking.errors import NatNetConnectionError

    assert issubclass(HandTimeoutError, BridgeError) and issubclass(NatNetConnectionError, BridgeError)
    assert issubclass(HandTimeoutError, TimeoutError)        # and still the builtin it means
    assert wamctl.CommandRefused.__module__.startswith("wamctl")
