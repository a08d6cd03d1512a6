"""WAMReach: move the tool (the palm centre, thesis frame 5) to a target."""

from __future__ import annotations

import numpy as np

from ..errors import EnvConfigError
from .base import WAMEnv
from .simulated import WAMSimEnv

GOAL_X = (0.40, 0.65)
GOAL_Y = (-0.25, 0.25)
GOAL_Z_ABOVE_TABLE = (0.10, 0.40)
SUCCESS_DISTANCE = 0.01  # m


def _goal_terms(achieved_goal, desired_goal) -> np.ndarray:
    return np.linalg.norm(np.asarray(achieved_goal) - np.asarray(desired_goal), axis=-1)


class ReachTask(WAMEnv):
    """The reach task's rules over any backend: a target drawn in the
    workspace, the tool's observed distance to it, success by the true tool
    position (the backend's ``ground_truth``). Mixed over the simulation:
    :class:`WAMReachEnv`."""

    defaults = {"objects": ()}

    reset_options = {"goal": "(x, y, z) of the target, base frame (m), inside the workspace"}

    def _reset_task(self, rng: np.random.Generator) -> None:
        self._put_object(None, rng)
        self.goal = np.array([rng.uniform(*GOAL_X), rng.uniform(*GOAL_Y),
                              self.table_z + rng.uniform(*GOAL_Z_ABOVE_TABLE)])
        if "goal" in self._options:
            try:
                goal = np.array([float(v) for v in self._options["goal"]])
            except (TypeError, ValueError):
                goal = np.array([])
            if goal.shape != (3,) or not np.isfinite(goal).all() or np.any(goal < self._workspace_lo) \
                    or np.any(goal > self._workspace_hi):
                raise EnvConfigError(f"reset(options=...): goal must be (x, y, z) inside the workspace "
                                     f"{self._workspace_lo.round(3).tolist()}..{self._workspace_hi.round(3).tolist()}"
                                     f" m, got {self._options['goal']!r}")
            self.goal = goal

    def _instruction(self) -> str:
        return "move the tool to the goal"

    def _goals(self, tool_p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return tool_p.copy(), self.goal.copy()

    def compute_reward(self, achieved_goal, desired_goal, info) -> np.ndarray | float:
        d = _goal_terms(achieved_goal, desired_goal)
        if self.cfg.reward_type == "sparse":
            r = -(d > SUCCESS_DISTANCE).astype(np.float64)
        else:
            r = -d
        return float(r) if np.ndim(r) == 0 else r

    def _evaluate(self, obs: dict, info: dict) -> tuple[float, bool]:
        d_obs = float(_goal_terms(obs["achieved_goal"], obs["desired_goal"]))
        d_true = float(np.linalg.norm(info["ground_truth"]["tool_position"] - self.goal))
        info["distance"] = d_obs
        info["is_success"] = bool(d_true <= SUCCESS_DISTANCE)
        reward = self.compute_reward(obs["achieved_goal"], obs["desired_goal"], info)
        info["reward_terms"] = {"distance": -d_obs, "within_1cm": float(d_obs <= SUCCESS_DISTANCE)}
        return reward, bool(self.cfg.terminate_on_success and info["is_success"])


class WAMReachEnv(ReachTask, WAMSimEnv):
    """Barrett WAM (4-DOF as in the thesis, or 7-DOF) with a BarrettHand on a
    table: bring the tool to a target position. The compiled controller runs
    underneath at 500 Hz; an environment step is one controller command,
    run for the step's duration (0.1 s at the default 10 Hz) and, with
    ``blend_steps``, on into the next step's as they blend.

    ## Action space

    ``Box(-1, 1, (k,), float32)``. Out-of-range entries are clipped; NaN or
    infinite entries raise :class:`wam_env.errors.InvalidAction`.

    | action_mode / arm    | k | entries                                                       | command per step |
    |----------------------|---|---------------------------------------------------------------|------------------|
    | cartesian, wam4      | 6 | dx, dy, dz (× max_step m), dJ3 (× max_rot_step rad), grasp, spread | DLS IK (tool position primary, J3 secondary) → ``move_joints`` synchronised trapezoid |
    | cartesian, wam7      | 8 | dx, dy, dz, rotation vector ωx, ωy, ωz (× max_rot_step rad), grasp, spread | ``move_cartesian`` 6-D straight line (§2.3.3) |
    | joint                | n+2 | dq_1..dq_n (× max_joint_step rad), grasp, spread              | ``move_joints`` trapezoid |

    * Position and rotation changes are relative to where the last command
      ends (the controller's ``rest_target``), in the base frame; the tool
      target is kept inside the workspace box (x 0.20..0.85, y −0.5..0.5,
      z 0.03..0.60 m above the table).
    * Why the 4-DOF arm gets one rotation entry, and why it is J3: once the
      tool position is fixed the arm has one degree of freedom left (§2.3.3;
      the thesis's Cartesian mode spends it on the one controlled position
      axis). The action's fourth entry changes J3, the upper arm's rotation:
      the elbow swivels about the shoulder–tool line and the hand turns about
      the tool point, while J1, J2 and J4 keep the tool where the position
      entries put it. J3 = 0 keeps the arm planar, which is also the approach
      closest to vertical (the in-plane approach pitch is not free: it is set
      by the tool position).
    * Each step's trapezoid accelerates, cruises and decelerates a third
      each (App. A.2) of 1.5 steps, within 95 % of the joint velocity limit
      and ``max_joint_accel``; the next step's move starts as it decelerates,
      superposed (the controller's via-point blending, §4.1), so consecutive
      steps flow into one motion and the reference does not stop at each
      step (``blend_steps=False``: rest to rest within each step, as before
      issue 15). The 7-DOF Cartesian line stays rest to rest within a step.
    * grasp: absolute finger target, −1 open (0 rad) … +1 closed (2.2 rad on
      the inner joints; the outer links follow by the BH8-280 coupling);
      spread: absolute, −1 = 0 … +1 = π (fingers 1 and 2 about the palm).
      The hand's set points move towards the targets at ``finger_speed`` /
      ``spread_speed`` in a 100 Hz loop, and a closing finger blocked by an
      object stops there (the BH8 firmware's stall stop, §2.6), holding with
      at most the servo's torque, until the next different target.

    ## Observation space

    ``Dict(observation, achieved_goal, desired_goal)`` (float64), what the
    test bed measures — never the simulator's state (that is in
    ``info["ground_truth"]``):

    | slice (wam4) | n entries | meaning |
    |---|---|---|
    | 0:n | n | joint positions from the motor encoders (rad) |
    | n:2n | n | the controller's velocity estimate (rad/s; moving average with controller="full") |
    | 2n:2n+3 | 3 | tool position from the encoders' forward kinematics (m, base frame) |
    | 2n+3:2n+9 | 6 | tool x and z (approach) axes in the base frame |
    | 2n+9:2n+13 | 4 | hand: finger 1, 2, 3 inner joints, spread (rad) |

    ``achieved_goal``: the tool position (encoders); ``desired_goal``: the
    target (m, base frame).

    ## Rewards

    * ``reward_type="sparse"`` (default): −1 while the tool is more than 1 cm
      from the target, else 0;
    * ``"dense"``: −distance (m).

    Computed from the observation (``compute_reward(achieved_goal,
    desired_goal, info)``, vectorised, as HER needs); ``info["is_success"]``
    uses the simulator's true tool position: within 1 cm.

    ## Starting state

    Arm at rest at the ready pose (tool at (0.5, 0, −0.1) m, approach
    straight down) plus uniform noise ±``start_noise`` (0.05 rad) per joint,
    hand open, controller in hold at the measured position. Target uniform in
    x 0.40..0.65, y −0.25..0.25, z 0.10..0.40 m above the table (every point
    reachable by both arms).

    ## Episode end

    * Truncation: 50 steps (5 s; ``max_episode_steps``), or the simulation
      diverged (``truncated`` with a warning; reset before stepping again).
    * Termination: only with ``terminate_on_success=True`` (default False,
      like Gymnasium-Robotics' Fetch tasks).

    ## Arguments

    ``gym.make("WAMReach-v0", arm="wam4", action_mode="cartesian",
    reward_type="sparse", control_hz=500, physics_hz=1000, policy_hz=10,
    mocap_hz=100, marker_noise=3e-4, marker_dropout=0.02, frame_dropout=0,
    calibration_error=(1e-3, 1e-3), disturbances=True, controller="full",
    max_step=0.03, max_rot_step=0.1, max_joint_step=0.1, max_joint_accel=40,
    finger_speed=2.0, spread_speed=1.5, finger_stall_lag=0.15,
    start_noise=0.05, terminate_on_success=False, auto_clear_faults=True,
    width=480, height=480, camera="overview", render_mode=None)`` — see
    :class:`wam_env.envs.config.WAMEnvConfig`. The physics runs at 1 kHz
    with elliptic friction cones (impratio 10) and MuJoCo's sleeping for
    bodies at rest; under deliberately harsh random actions on the grasp
    task about one step in 10 000 diverged (the episode is then truncated);
    ``physics_hz=2000`` showed none, at half the speed; ``physics_hz=500``
    runs about 1.5x faster (the scripted grasp: box 97 % instead of 99 %).

    ## Info

    ``is_success``, ``distance`` (observed), ``controller_ticks`` (the step's
    500 Hz log, :class:`wam_gad.records.ControllerTicks`), ``tracking`` (the
    step's 100 Hz frames; no trackable in this task), ``faults`` (controller
    fault bits raised during the step), ``faults_cleared``,
    ``command_refused`` (the controller's reason, or None), ``diverged``,
    ``ground_truth``.

    ## Version history

    * v0: initial version.
    """
