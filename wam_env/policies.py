"""A policy by name, for evaluation and grasp experiments: ``scripted`` (the
scripted grasp, optionally with its parameters), a behaviour-cloned ``.pt``
(:mod:`wam_env.bc`), a stable-baselines3 ``.zip`` (SAC or PPO), or
``module:factory``, a user's own (``factory(env)`` returns a :class:`Policy`)."""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import gymnasium as gym

from .cli_args import missing_extra
from .errors import EnvConfigError
from .scripted import ScriptedGrasp, ScriptParameters


@dataclass
class Policy:
    """``act(obs, info) -> action``; ``start(info)`` with each reset's info;
    ``name`` as the grasp database records it."""

    name: str
    act: Callable[[Any, dict], Any]
    start: Callable[[dict], None]


def load_policy(which: str, env: gym.Env, *, algo: str | None = None,
                params: ScriptParameters | None = None) -> Policy:
    """``which``: ``scripted`` or a path to a ``.pt`` or ``.zip`` model; ``algo``
    (``sac``/``ppo``) names an SB3 model's class (else both are tried)."""
    if which == "scripted":
        p = ScriptedGrasp(env, params)
        return Policy("scripted", p, p.reset)
    if params is not None:
        raise EnvConfigError(f"script parameters are for the scripted grasp, not for the model {which}")
    if ":" in which and not which.endswith((".pt", ".zip")):
        module, _, name = which.partition(":")
        try:
            factory = getattr(importlib.import_module(module), name)
        except (ImportError, AttributeError) as e:
            raise EnvConfigError(f"policy {which!r}: no factory {name!r} in module {module!r} ({e})") from None
        policy = factory(env)
        if not isinstance(policy, Policy):
            raise EnvConfigError(f"policy {which!r}: {name}(env) returned {type(policy).__name__}, not a "
                                 "wam_env.policies.Policy")
        return policy
    if which.endswith(".pt"):
        try:
            from .bc import BCPolicy
        except ModuleNotFoundError as e:
            raise missing_extra(e) from None
        p = BCPolicy(which, env)
        return Policy(which, p, p.reset)
    try:
        from stable_baselines3 import PPO, SAC
    except ModuleNotFoundError as e:
        raise missing_extra(e) from None
    classes = {"sac": (SAC,), "ppo": (PPO,)}.get(algo or "", (SAC, PPO))
    model, errors = None, []
    for cls in classes:
        try:
            model = cls.load(which, env=env, device="cpu")
            break
        except Exception as e:  # noqa: BLE001 - the wrong class for this file, or no such file
            errors.append(f"{cls.__name__}: {type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}")
    if model is None:
        raise EnvConfigError(f"could not load {which} as a stable-baselines3 model ({'; '.join(errors)})")
    return Policy(which, lambda obs, info: model.predict(obs, deterministic=True)[0], lambda info: None)


__all__ = ["Policy", "load_policy"]
