"""A grasp study's specification (``wam experiment run SPEC.toml``): a grid
of episodes, objects × approaches × perturbations × policies × seeds.

.. code-block:: toml

    name = "library-scripted"            # the study's name in the database
    description = "the scripted grasp over the object library"
    env = "WAMGrasp-v0"                  # default
    env_kwargs = {}                      # further gym.make keywords (not objects)
    objects = ["box", "mug"]             # or "library": every object
    policies = ["scripted"]              # "scripted", or a model's path (.zip SB3, .pt behaviour cloning)
    seeds = 20                           # seeds 0..19; or a list [3, 5, 8]

    [[approach]]                         # the scripted grasp's parameters (ScriptParameters fields);
    name = "default"                     # default: one approach, "default", the parameters as they are
    [[approach]]
    name = "higher"
    approach_height = 0.15

    [perturb]                            # each a list; left out: drawn per episode (mass, friction) or none
    mass_scale = [1.0, 1.5]              # × the object's nominal mass
    friction = [0.6, 1.0]                # the object's sliding friction
    pose_error_mm = [[0, 0], [10, 0]]    # error of the tracked position the policy sees (x, y; base frame)

A model policy runs with the approach "default" only (approaches are the
scripted grasp's). Each episode's cell is a dict of its coordinates on these
axes; a cell is done once the database holds a finished episode of it.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym

from wam_description.objects import OBJECTS

from ..errors import EnvConfigError
from ..scripted import ScriptParameters

_TOP = {"name", "description", "env", "env_kwargs", "objects", "policies", "seeds", "approach", "perturb"}
_PERTURB = {"mass_scale", "friction", "pose_error_mm"}
DEFAULT_APPROACH = "default"


@dataclass(frozen=True)
class Approach:
    """A named set of the scripted grasp's parameters."""

    name: str
    params: dict = field(default_factory=dict)

    def script_parameters(self) -> ScriptParameters:
        return ScriptParameters(**self.params)


@dataclass(frozen=True)
class StudySpec:
    name: str
    objects: tuple[str, ...]
    policies: tuple[str, ...] = ("scripted",)
    seeds: tuple[int, ...] = tuple(range(10))
    description: str = ""
    env: str = "WAMGrasp-v0"
    env_kwargs: dict = field(default_factory=dict)
    approaches: tuple[Approach, ...] = (Approach(DEFAULT_APPROACH),)
    mass_scale: tuple[float | None, ...] = (None,)
    friction: tuple[float | None, ...] = (None,)
    pose_error_mm: tuple[tuple[float, float], ...] = ((0.0, 0.0),)
    text: str = ""                                  # the TOML as written

    def cells(self) -> list[dict[str, Any]]:
        """Every episode of the grid, in the order they run (object-major, seeds innermost)."""
        out = []
        for obj, policy, approach, m, mu, err in itertools.product(
                self.objects, self.policies, self.approaches, self.mass_scale, self.friction, self.pose_error_mm):
            if policy != "scripted" and approach.name != DEFAULT_APPROACH:
                continue
            for seed in self.seeds:
                out.append({"object": obj, "policy": policy, "approach": approach.name, "mass_scale": m,
                            "friction": mu, "pose_error_mm": list(err), "seed": seed})
        return out

    def approach(self, name: str) -> Approach:
        return next(a for a in self.approaches if a.name == name)

    def to_json(self) -> dict[str, Any]:
        """The spec as the database keeps it (JSON types: lists, not tuples)."""
        d = dataclasses.asdict(self)
        d.pop("text")
        return json.loads(json.dumps(d))


def cell_key(cell: dict[str, Any]) -> str:
    """A cell's identity (its coordinates, canonical JSON)."""
    return json.dumps(cell, sort_keys=True, separators=(",", ":"))


def _err(where: str, msg: str) -> EnvConfigError:
    return EnvConfigError(f"{where}: {msg}")


def _numbers(where: str, v: Any, lo: float, hi: float) -> tuple[float, ...]:
    if not isinstance(v, list) or not v:
        raise _err(where, f"a non-empty list of numbers in ({lo:g}, {hi:g}], got {v!r}")
    out = []
    for x in v:
        if isinstance(x, bool) or not isinstance(x, (int, float)) or not lo < x <= hi:
            raise _err(where, f"each a number in ({lo:g}, {hi:g}], got {x!r}")
        out.append(float(x))
    return tuple(out)


def parse_spec(text: str, where: str = "spec") -> StudySpec:
    """A :class:`StudySpec` from TOML text, every field checked; errors name the field and what is accepted."""
    try:
        d = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise _err(where, f"not valid TOML ({e})") from None
    unknown = sorted(set(d) - _TOP)
    if unknown:
        raise _err(where, f"unknown key(s) {', '.join(unknown)}; a spec has {', '.join(sorted(_TOP))}")
    name = d.get("name")
    if not isinstance(name, str) or not name.strip() or len(name) > 128 or name.strip().isdigit():
        raise _err(where, f"name: a study's name (1-128 characters, not only digits: those are ids) is required, "
                          f"got {name!r}")
    objects = d.get("objects")
    if objects == "library":
        objects = list(OBJECTS)
    if not isinstance(objects, list) or not objects or not all(isinstance(o, str) for o in objects):
        raise _err(where, f"objects: a list of object names or \"library\", got {objects!r}")
    bad = [o for o in objects if o not in OBJECTS]
    if bad:
        raise _err(where, f"objects: unknown {', '.join(bad)}; the library: {', '.join(OBJECTS)} (wam objects)")
    policies = d.get("policies", ["scripted"])
    if not isinstance(policies, list) or not policies or not all(isinstance(p, str) and p for p in policies):
        raise _err(where, f"policies: a list of \"scripted\" or model paths, got {policies!r}")
    for p in policies:
        if p != "scripted" and not Path(p).is_file():
            raise _err(where, f"policies: no model file {p} (a stable-baselines3 .zip or a train_bc.py .pt)")
    seeds = d.get("seeds", 10)
    if isinstance(seeds, int) and not isinstance(seeds, bool) and 1 <= seeds <= 100_000:
        seeds = tuple(range(seeds))
    elif isinstance(seeds, list) and seeds and all(isinstance(s, int) and not isinstance(s, bool) and s >= 0
                                                   for s in seeds) and len(set(seeds)) == len(seeds):
        seeds = tuple(seeds)
    else:
        raise _err(where, f"seeds: a count (1-100000) or a list of distinct seeds >= 0, got {seeds!r}")
    env_kwargs = d.get("env_kwargs", {})
    if not isinstance(env_kwargs, dict) or "objects" in env_kwargs:
        raise _err(where, f"env_kwargs: a table of gym.make keywords other than objects (objects is its own key), "
                          f"got {env_kwargs!r}")
    env = str(d.get("env", "WAMGrasp-v0"))
    if env not in gym.registry:
        raise _err(where, f"env: {env!r} is not a registered environment; the grasp task's: WAMGrasp-v0, "
                          "WAMGraspReal-v0")
    approaches = []
    defaults = ScriptParameters()
    fields = {f.name for f in dataclasses.fields(ScriptParameters)}
    for k, a in enumerate(d.get("approach", [{"name": DEFAULT_APPROACH}])):
        if not isinstance(a, dict) or not isinstance(a.get("name"), str) or not a["name"]:
            raise _err(where, f"approach {k + 1}: a table with a name, got {a!r}")
        params = {key: v for key, v in a.items() if key != "name"}
        bad = sorted(set(params) - fields)
        if bad:
            raise _err(where, f"approach {a['name']!r}: unknown parameter(s) {', '.join(bad)}; the scripted "
                              f"grasp's: {', '.join(sorted(fields))}")
        for key, v in params.items():
            want = getattr(defaults, key)
            if isinstance(want, (int, float)) and not isinstance(want, bool):
                ok = isinstance(v, (int, float)) and not isinstance(v, bool)
            else:                                       # the per-family or per-object tables
                ok = isinstance(v, dict) and all(isinstance(x, (int, float)) and not isinstance(x, bool)
                                                 for x in v.values())
            if not ok:
                kind = "a number" if isinstance(want, (int, float)) else "a table of numbers by family or object"
                raise _err(where, f"approach {a['name']!r}: {key} must be {kind}, got {v!r}")
        try:
            ScriptParameters(**params)                  # checks its tables' keys
        except (TypeError, ValueError) as e:
            raise _err(where, f"approach {a['name']!r}: {e}") from None
        approaches.append(Approach(a["name"], params))
    names = [a.name for a in approaches]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise _err(where, f"approach: each name once, got {', '.join(map(repr, twice))} more than once")
    if any(p != "scripted" for p in policies) and DEFAULT_APPROACH not in names:
        raise _err(where, f"approach: a model policy runs with the approach {DEFAULT_APPROACH!r}; name one so")
    perturb = d.get("perturb", {})
    if not isinstance(perturb, dict) or set(perturb) - _PERTURB:
        raise _err(where, f"perturb: a table of {', '.join(sorted(_PERTURB))}, got {perturb!r}")
    mass = _numbers(f"{where}: perturb.mass_scale", perturb["mass_scale"], 0, 5) if "mass_scale" in perturb else (None,)
    mu = _numbers(f"{where}: perturb.friction", perturb["friction"], 0, 5) if "friction" in perturb else (None,)
    errs = perturb.get("pose_error_mm", [[0, 0]])
    if not isinstance(errs, list) or not errs or not all(
            isinstance(e, list) and len(e) == 2 and all(isinstance(x, (int, float)) and not isinstance(x, bool)
                                                        and abs(x) <= 100 for x in e) for e in errs):
        raise _err(where, f"perturb.pose_error_mm: a list of [dx, dy] pairs within ±100 mm, got {errs!r}")
    for axis, values in (("objects", objects), ("policies", policies), ("perturb.mass_scale", mass),
                         ("perturb.friction", mu), ("perturb.pose_error_mm", [tuple(map(float, e)) for e in errs])):
        twice = sorted({repr(v) for v in values if list(values).count(v) > 1})
        if twice:                       # a value twice would make two episodes of one cell
            raise _err(where, f"{axis}: each value once, got {', '.join(twice)} more than once")
    return StudySpec(name=name.strip(), objects=tuple(objects), policies=tuple(policies), seeds=seeds,
                     description=str(d.get("description", "")), env=env,
                     env_kwargs=dict(env_kwargs), approaches=tuple(approaches), mass_scale=mass, friction=mu,
                     pose_error_mm=tuple((float(x), float(y)) for x, y in errs), text=text)


def load_spec(path: Path) -> StudySpec:
    try:
        text = Path(path).read_text()
    except OSError as e:
        raise EnvConfigError(f"{path}: cannot read the study spec ({e.strerror})") from None
    return parse_spec(text, str(path))


__all__ = ["Approach", "DEFAULT_APPROACH", "StudySpec", "cell_key", "load_spec", "parse_spec"]
