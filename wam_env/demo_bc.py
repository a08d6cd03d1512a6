"""Q-filtered behaviour cloning beside SAC's actor loss.

Demonstrations in the replay buffer (:mod:`wam_env.demonstrations`) show SAC
successes, but the actor learns from them only through the critic, and an
off-policy grasp learner then swings: its evaluations rise to 95 % and fall
back to 75 % (README). Nair et al. (2018, "Overcoming exploration in
reinforcement learning with demonstrations", eqs. 4–5) add to the actor's loss
a behaviour-cloning term on the demonstrations, filtered by the critic:

    L_BC = λ · mean_i  ||π(s_i) − a_i||² · 1[Q(s_i, a_i) > Q(s_i, π(s_i))]

so the actor is pulled towards a demonstrated action only where the critic
still rates it above the actor's own, and the pull fades as the policy
overtakes the demonstrations. π is the deterministic (mean) action, the one an
evaluation runs; Q is the smaller of SAC's two critics.

:class:`QFilteredBC` adds it as a callback: after each rollout, once learning
has started, as many actor steps on a batch of demonstrations as SAC takes
gradient steps. Each is a step of its own on the actor's optimizer (the
paper takes one step on the summed loss): SAC's ``train`` stays untouched,
and the model stays a plain SAC (saved and loaded as one). Adam scales each
step, so λ weighs the two pulls only roughly.
"""

from __future__ import annotations

import math

import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback

from .demonstrations import DemoSet


def q_filtered_bc_loss(pi: th.Tensor, demo_actions: th.Tensor, q_demo: th.Tensor, q_pi: th.Tensor,
                       weight: float) -> tuple[th.Tensor, th.Tensor]:
    """``L_BC`` (module docstring) of a batch: ``pi`` the actor's actions
    ``(n, k)``, ``demo_actions`` the demonstrated ones (both in the actor's
    [-1, 1] scale), ``q_demo`` and ``q_pi`` their values ``(n,)``. Returns the
    loss and the filter's mask (1 where the demonstration is kept)."""
    keep = (q_demo > q_pi).to(pi.dtype).detach()
    per_row = ((pi - demo_actions) ** 2).sum(dim=1)
    return weight * (keep * per_row).mean(), keep


class QFilteredBC(BaseCallback):
    """The Q-filtered behaviour-cloning step (module docstring) for an SB3
    SAC model. ``weight`` is λ; ``batch_size`` demonstrations per step."""

    def __init__(self, demos: DemoSet, weight: float = 1.0, batch_size: int = 128, seed: int = 0,
                 verbose: int = 0) -> None:
        super().__init__(verbose)
        if not (math.isfinite(weight) and weight > 0):
            raise ValueError(f"QFilteredBC: weight must be a finite number > 0, got {weight}")
        self.demos = demos
        self.weight = weight
        self.batch_size = batch_size
        self.rng = np.random.default_rng(seed)
        self.steps = 0
        self.kept_fraction: float | None = None      # the last step's filter, for the log and the tests
        self._collected = 0                           # transitions of the rollout now ending

    def _on_training_start(self) -> None:
        obs, actions = self.demos.arrays()
        device = self.model.device
        self._obs = {k: th.as_tensor(v, device=device) for k, v in obs.items()}
        # the actor's scale: SB3 squashes to [-1, 1] and rescales to the action space
        self._actions = th.as_tensor(self.model.policy.scale_action(actions), dtype=th.float32, device=device)

    def _on_rollout_start(self) -> None:
        self._collected = 0

    def _on_step(self) -> bool:
        self._collected += self.model.n_envs
        return True

    def _on_rollout_end(self) -> None:
        model = self.model
        if model.num_timesteps <= model.learning_starts:
            return
        # SAC's own count (OffPolicyAlgorithm.learn): -1 is one step per transition collected
        for _ in range(self._collected if model.gradient_steps < 0 else model.gradient_steps):
            self.step()

    def step(self) -> float:
        """One actor step on a batch of demonstrations; returns ``L_BC``."""
        idx = th.as_tensor(self.rng.integers(0, len(self._actions), size=self.batch_size))
        obs = {k: v[idx] for k, v in self._obs.items()}
        demo = self._actions[idx]
        actor, critic = self.model.actor, self.model.critic
        pi = actor(obs, deterministic=True)
        with th.no_grad():
            q_demo = th.min(th.cat(critic(obs, demo), dim=1), dim=1).values
            q_pi = th.min(th.cat(critic(obs, pi.detach()), dim=1), dim=1).values
        loss, keep = q_filtered_bc_loss(pi, demo, q_demo, q_pi, self.weight)
        actor.optimizer.zero_grad()
        loss.backward()
        actor.optimizer.step()
        self.steps += 1
        self.kept_fraction, value = keep.mean().item(), loss.item()
        self.logger.record("train/bc_loss", value)
        self.logger.record("train/bc_kept", self.kept_fraction)
        return value
