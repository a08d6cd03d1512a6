"""Command-line arguments the environment scripts share, checked before any
work starts: a mistake is one line naming the argument, what was wrong and
what is accepted (argparse's ``error``, exit 2), never a traceback."""

from __future__ import annotations

import argparse
import json
import os
import sys
from typing import Any

import gymnasium as gym

from wam_description.objects import OBJECTS

from .errors import EnvConfigError


def json_object(text: str) -> dict[str, Any]:
    """``--env-kwargs``: a JSON object of ``gym.make`` keywords."""
    try:
        value = json.loads(text)
    except json.JSONDecodeError as e:
        raise argparse.ArgumentTypeError(f"not JSON ({e.msg} at column {e.colno}); give a JSON object with "
                                         "double quotes, e.g. '{\"objects\": \"box\"}'") from None
    if not isinstance(value, dict):
        raise argparse.ArgumentTypeError(f"must be a JSON object {{...}} of gym.make keywords, got a "
                                         f"{type(value).__name__}")
    return value


def object_list(text: str) -> tuple[str, ...]:
    """``--objects``: comma-separated names of the scene's objects."""
    names = tuple(o.strip() for o in text.split(",") if o.strip())
    unknown = [o for o in names if o not in OBJECTS]
    if unknown or not names:
        raise argparse.ArgumentTypeError(f"unknown object(s) {', '.join(unknown) or '(none given)'}; the objects: "
                                         f"{', '.join(sorted(OBJECTS))}")
    return names


def make_env(ap: argparse.ArgumentParser, env_id: str, kwargs: dict[str, Any]) -> gym.Env:
    """``gym.make`` with a bad id or keyword reported as a one-line argument error."""
    try:
        return gym.make(env_id, **kwargs)
    except gym.error.Error as e:
        ap.error(f"--env {env_id}: {e}")
    except EnvConfigError as e:
        ap.error(f"--env-kwargs: {e}")
    except TypeError as e:                     # a keyword the environment does not take
        ap.error(f"--env-kwargs: {e}")
    raise AssertionError("unreachable")


def merge_objects(ap: argparse.ArgumentParser, kwargs: dict[str, Any], objects: tuple[str, ...] | None) -> None:
    """``--objects`` into the keywords; refused where ``--env-kwargs`` says otherwise."""
    if objects is None:
        return
    given = kwargs.get("objects")
    if given is not None:
        given = (given,) if isinstance(given, str) else tuple(given)
        if given != objects:
            ap.error(f"--objects {','.join(objects)} and --env-kwargs objects {','.join(given)} disagree; give one")
    kwargs["objects"] = objects


QUICK_ENV = "WAM_QUICK"


def quick(args: argparse.Namespace, **caps: int) -> argparse.Namespace:
    """``WAM_QUICK=1`` (set by the README test, ``tests/docs/test_readme.py``):
    each named count is capped (``episodes=3``: at most 3 episodes), so a
    command the README shows training or evaluating for minutes runs as
    written in seconds. Each cap applied is said on stderr; unset, nothing
    changes."""
    if os.environ.get(QUICK_ENV, "") in ("", "0"):
        return args
    for name, cap in caps.items():
        value = getattr(args, name)
        if value is not None and value > cap:
            print(f"{QUICK_ENV}: --{name.replace('_', '-')} {value} -> {cap}", file=sys.stderr)
            setattr(args, name, cap)
    return args


def missing_extra(error: ModuleNotFoundError, extra: str = "rl") -> SystemExit:
    """A script's one-line exit for a package of an extra not installed here
    (``make demo`` installs what the demo needs; ``make install`` or
    ``make test`` the rest)."""
    return SystemExit(f"{os.path.basename(sys.argv[0])}: {error.name} is not installed here; run make install "
                      f"(or pip install torch==2.13.0 'wam-testbed[{extra}]')")
