"""Train a stable-baselines3 policy on a WAM environment.

    .venv/bin/python scripts/train.py --env WAMReach-v0                 # SAC + HER (default for reach)
    .venv/bin/python scripts/train.py --env WAMGrasp-v0 --algo sac --env-kwargs '{"reward_type": "dense"}'
    .venv/bin/python scripts/train.py --env WAMGrasp-v0 --algo ppo --num-envs 4   # 4 worlds, batched
    .venv/bin/python scripts/train.py --env WAMGrasp-v0 --her --demos 100   # SAC + HER from scripted demonstrations
    .venv/bin/python scripts/train.py --env WAMGrasp-v0 --her --demos 100 --bc-weight 1   # and Q-filtered cloning
    .venv/bin/python scripts/train.py --env WAMReach-v0 --ray-tune 8        # a Ray Tune sweep of 8 trainings

Writes into --out (default runs/<env>-<algo>-<seed>): checkpoints
(``checkpoints/model_<steps>.zip``), the final ``model.zip`` and
``best_model.zip`` (the policy of the best evaluation so far; the HER replay
buffer is not saved), ``progress.csv`` (SB3's logger), and ``evaluations.jsonl``:
one line per evaluation with the timestep, the wall-clock seconds since the
start, the success rate and the mean return over --eval-episodes
deterministic episodes on a separate environment. Stops at --timesteps, at
--max-minutes of wall time, or (with --stop-at) once the success rate
reaches that value. The last line printed is one JSON object with the
outcome (the time to the first evaluation at or above 0.9 included).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
from tqdm import tqdm

import wam_env  # noqa: F401  (registers the environments)
from wam_env.cli import OneLineParser
from wam_env.cli_args import json_object, make_env, missing_extra, quick


def evaluate_policy_success(model, env: gym.Env, episodes: int, seed: int) -> tuple[float, float]:
    """Success rate (``info["is_success"]`` at the episode's last step, as
    Gymnasium-Robotics and SB3 count it) and mean return."""
    successes, returns = [], []
    for k in range(episodes):
        obs, info = env.reset(seed=seed + k)
        done, ret = False, 0.0
        while not done:
            action, _ = model.predict(obs, deterministic=True)
            obs, r, term, trunc, info = env.step(action)
            ret += float(r)
            done = term or trunc
        successes.append(bool(info.get("is_success", False)))
        returns.append(ret)
    return float(np.mean(successes)), float(np.mean(returns))


def main(argv: list[str] | None = None) -> int:
    ap = OneLineParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--env", default="WAMReach-v0", help="environment id (default: WAMReach-v0)")
    ap.add_argument("--algo", choices=["sac", "ppo"], default="sac", help="(default: sac)")
    ap.add_argument("--her", dest="her", action="store_true", default=None,
                    help="SAC with a HER replay buffer (default: on for the reach task)")
    ap.add_argument("--no-her", dest="her", action="store_false")
    ap.add_argument("--env-kwargs", type=json_object, default={}, help="JSON object of gym.make kwargs (default: {})")
    ap.add_argument("--timesteps", type=int, default=100_000, help="(default: 100000)")
    ap.add_argument("--max-minutes", type=float, default=40.0, help="stop after this much wall time (default: 40)")
    ap.add_argument("--num-envs", type=int, default=1,
                    help="worlds collected in parallel (default: 1)")
    ap.add_argument("--vec", choices=["batched", "subproc"], default="batched",
                    help="how --num-envs > 1 worlds run: batched (one process, their physics on C++ threads: "
                         "wam_env.envs.vector) or subproc (SB3's SubprocVecEnv, a process each) (default: batched)")
    ap.add_argument("--seed", type=int, default=0, help="(default: 0)")
    ap.add_argument("--eval-every", type=int, default=2_000,
                    help="environment steps between evaluations (default: 2000)")
    ap.add_argument("--eval-episodes", type=int, default=20, help="(default: 20)")
    ap.add_argument("--stop-at", type=float, default=None,
                    help="stop once the success rate reaches this (default: train to --timesteps)")
    ap.add_argument("--checkpoint-every", type=int, default=10_000, help="(default: 10000)")
    ap.add_argument("--learning-starts", type=int, default=1_000, help="(default: 1000)")
    ap.add_argument("--demos", type=int, default=0,
                    help="SAC: scripted-grasp episodes put into the replay buffer before learning (grasp task) "
                         "(default: 0)")
    ap.add_argument("--bc-weight", type=float, default=0.0,
                    help="SAC with --demos: the weight of a Q-filtered behaviour-cloning loss on the successful "
                         "demonstrations beside the actor's own (wam_env.demo_bc; Nair et al. 2018) "
                         "(default: 0, none)")
    ap.add_argument("--learning-rate", type=float, default=None,
                    help="(default: 1e-3 for SAC, 3e-4 for PPO)")
    ap.add_argument("--gamma", type=float, default=None, help="discount (default: 0.95 for SAC, 0.98 for PPO)")
    ap.add_argument("--out", type=Path, default=None, help="run directory (default: runs/<env>-<algo>[-her]-<seed>)")
    ap.add_argument("--ray-tune", type=int, default=0, metavar="TRIALS",
                    help="a Ray Tune sweep of TRIALS trainings instead of one: learning rate (log-uniform 1e-4 to "
                         "3e-3) and gamma (0.95 or 0.98) drawn per trial, each trial's curve and best model in its "
                         "own directory under --out, the sweep's summary in --out/sweep.json (default: 0, no sweep)")
    ap.add_argument("--ray", nargs="?", const="", default=None, metavar="ADDRESS",
                    help="the sweep's Ray cluster (default: a local instance of --tune-workers CPUs)")
    ap.add_argument("--tune-workers", type=int, default=2, help="trials at once on a local Ray instance (default: 2)")
    args = quick(ap.parse_args(argv), timesteps=400, learning_starts=100, eval_every=200, eval_episodes=2,
                 checkpoint_every=200, demos=2)
    make_env(ap, args.env, args.env_kwargs).close()     # a bad id or keyword: one line, before any work
    if args.demos and (args.algo != "sac" or "Grasp" not in args.env):
        ap.error("--demos needs --algo sac on a grasp task (the demonstrations are scripted grasps)")
    if not (math.isfinite(args.bc_weight) and args.bc_weight >= 0):
        ap.error(f"argument --bc-weight: must be a finite number >= 0, got {args.bc_weight}")
    if args.bc_weight and not args.demos:
        ap.error(f"argument --bc-weight: a weight > 0 ({args.bc_weight}) needs --demos N > 0, the demonstrations "
                 "it clones")
    if args.ray_tune:
        return tune_sweep(ap, args)
    print(json.dumps(train(ap, args)))
    return 0


def train(ap: argparse.ArgumentParser, args: argparse.Namespace, on_evaluation=None) -> dict:
    """One training run of the parsed ``args``; ``on_evaluation(record)``
    after each evaluation (a sweep's trial reports it to Tune). Returns the
    run's outcome (the JSON line main prints)."""

    try:
        import torch
        from stable_baselines3 import PPO, SAC
        from stable_baselines3.common.callbacks import BaseCallback, CallbackList, CheckpointCallback
        from stable_baselines3.common.env_util import make_vec_env
        from stable_baselines3.common.logger import configure
        from stable_baselines3.common.vec_env import SubprocVecEnv, VecMonitor

        from wam_env.sb3 import BatchedVecEnv, LightInfoHerReplayBuffer
    except ModuleNotFoundError as e:
        raise missing_extra(e) from None

    torch.set_num_threads(1)  # two cores: one for the simulation, one for the learner
    env_kwargs = args.env_kwargs
    her = args.her if args.her is not None else (args.algo == "sac" and "Reach" in args.env)
    if her and args.algo != "sac":
        ap.error("HER needs an off-policy algorithm: use --algo sac")
    out = args.out or Path("runs") / f"{args.env}-{args.algo}{'-her' if her else ''}-{args.seed}"
    (out / "checkpoints").mkdir(parents=True, exist_ok=True)
    eval_env = gym.make(args.env, **env_kwargs)
    # the run's environment in full, its defaults too: a default may change after the run
    cfg = getattr(eval_env.unwrapped, "cfg", None)
    (out / "config.json").write_text(json.dumps({**vars(args), "out": str(out), "her": her,
                                                 "env_kwargs": env_kwargs,
                                                 "env_config": dataclasses.asdict(cfg) if dataclasses.is_dataclass(cfg)
                                                 else None}, indent=2, default=str))

    if args.num_envs < 1:
        ap.error(f"argument --num-envs: must be >= 1, got {args.num_envs}")
    if args.vec == "batched" and gym.spec(args.env.split(":")[-1]).vector_entry_point is not None:
        venv = VecMonitor(BatchedVecEnv.make(args.env, args.num_envs, seed=args.seed, env_kwargs=env_kwargs))
    else:
        vec_cls = SubprocVecEnv if args.num_envs > 1 else None
        # "wam_env:<id>": SubprocVecEnv workers are fresh interpreters; the module
        # prefix makes gym.make import (and so register) wam_env there
        env_id = args.env if ":" in args.env else f"wam_env:{args.env}"
        venv = make_vec_env(env_id, n_envs=args.num_envs, seed=args.seed, env_kwargs=env_kwargs, vec_env_cls=vec_cls)

    if args.algo == "sac":
        # reach: rl-baselines3-zoo's FetchReach SAC+HER settings ([64, 64]);
        # grasp: the larger networks of its pick-and-place settings
        net = [64, 64] if "Reach" in args.env else [256, 256, 256]
        kw = dict(learning_starts=args.learning_starts, batch_size=256, buffer_size=1_000_000,
                  gamma=0.95 if args.gamma is None else args.gamma,
                  learning_rate=1e-3 if args.learning_rate is None else args.learning_rate, tau=0.05,
                  policy_kwargs=dict(net_arch=net))
        if her:
            # the infos, their scalars only, where the task's reward reads them (the dense grasp, a fall penalty)
            kw.update(replay_buffer_class=LightInfoHerReplayBuffer,
                      replay_buffer_kwargs=dict(n_sampled_goal=4, goal_selection_strategy="future",
                                                copy_info_dict=bool(getattr(eval_env.unwrapped, "reward_reads_info",
                                                                            False))))
        model = SAC("MultiInputPolicy", venv, seed=args.seed, verbose=0, device="cpu", **kw)
    else:
        model = PPO("MultiInputPolicy", venv, seed=args.seed, verbose=0, device="cpu", n_steps=1024 // args.num_envs,
                    batch_size=256, gae_lambda=0.95, gamma=0.98 if args.gamma is None else args.gamma, ent_coef=0.0,
                    learning_rate=3e-4 if args.learning_rate is None else args.learning_rate)
    model.set_logger(configure(str(out), ["csv"]))
    demo_stats, callbacks = None, []
    if args.demos:
        from wam_env.demonstrations import DemoSet, add_scripted_demonstrations
        # as many worlds as the model has environments, with the training environment's arguments
        demo_env = gym.make(args.env, **env_kwargs) if args.num_envs == 1 else \
            BatchedVecEnv.make(args.env, args.num_envs, env_kwargs=env_kwargs)
        kept = DemoSet()
        demo_stats = add_scripted_demonstrations(model, demo_env, args.demos, keep=kept)
        demo_env.close()
        if args.bc_weight:
            if not len(kept):
                ap.error(f"argument --bc-weight: none of the {args.demos} scripted demonstrations succeeded; "
                         "nothing to clone (run more with --demos)")
            from wam_env.demo_bc import QFilteredBC
            callbacks.append(QFilteredBC(kept, weight=args.bc_weight, seed=args.seed))

    start = time.monotonic()
    log_path = out / "evaluations.jsonl"
    log_path.write_text("")
    state: dict = {"first_90": None, "best": 0.0, "best_rec": None, "last": None}

    class Progress(BaseCallback):
        """tqdm bar, periodic evaluation, wall-time and success stops."""

        def _on_training_start(self) -> None:
            self.bar = tqdm(total=args.timesteps, unit="step", desc=f"{args.algo} {args.env}", file=sys.stderr,
                            mininterval=2.0)
            self.next_eval = args.eval_every

        def _on_step(self) -> bool:
            self.bar.update(self.num_timesteps - self.bar.n)
            if self.num_timesteps >= self.next_eval:
                self.next_eval += args.eval_every
                sr, ret = evaluate_policy_success(self.model, eval_env, args.eval_episodes, seed=10_000)
                wall = time.monotonic() - start
                rec = {"timesteps": int(self.num_timesteps), "wall_s": round(wall, 1), "success_rate": sr,
                       "mean_return": ret}
                with log_path.open("a") as f:
                    f.write(json.dumps(rec) + "\n")
                state["last"] = rec
                if on_evaluation is not None:
                    on_evaluation(rec)
                if sr > state["best"] or state["best_rec"] is None:
                    # the best evaluation's policy (off-policy learning on this task oscillates)
                    self.model.save(out / "best_model")
                    state["best_rec"] = rec
                state["best"] = max(state["best"], sr)
                if sr >= 0.9 and state["first_90"] is None:
                    state["first_90"] = rec
                # the bar's own clock gives the wall time; the postfix is the last evaluation's, named so
                self.bar.set_postfix(last_eval=f"{sr:.2f} at {int(self.num_timesteps)}", best=f"{state['best']:.2f}")
                if args.stop_at is not None and sr >= args.stop_at:
                    return False
            if time.monotonic() - start > args.max_minutes * 60:
                return False
            return True

        def _on_training_end(self) -> None:
            self.bar.close()

    ckpt = CheckpointCallback(save_freq=max(1, args.checkpoint_every // args.num_envs),
                              save_path=str(out / "checkpoints"), name_prefix="model")
    model.learn(total_timesteps=args.timesteps, callback=CallbackList([ckpt, *callbacks, Progress()]))
    model.save(out / "model")
    venv.close()
    eval_env.close()
    result = {"env": args.env, "algo": args.algo, "her": her, "timesteps": int(model.num_timesteps),
              "wall_s": round(time.monotonic() - start, 1), "best_success_rate": state["best"],
              "best_evaluation": state["best_rec"], "best_model": str(out / "best_model.zip"),
              "last_evaluation": state["last"], "first_at_or_above_0.9": state["first_90"], "model": str(out / "model.zip"),
              "demonstrations": None if demo_stats is None else vars(demo_stats)}
    return result


def tune_sweep(ap: argparse.ArgumentParser, args: argparse.Namespace) -> int:
    """``--ray-tune TRIALS``: the training of ``args`` as Ray Tune trials of
    one CPU each, reporting every evaluation; the best trial by its best
    success rate."""
    try:
        from ray import tune
    except ModuleNotFoundError as e:
        raise missing_extra(e, "ray") from None
    from wam_env.collect import ray_session
    if args.tune_workers < 1:
        ap.error(f"argument --tune-workers: must be >= 1, got {args.tune_workers}")
    root = (args.out or Path("runs") / f"{args.env}-{args.algo}-tune-{args.seed}").resolve()
    root.mkdir(parents=True, exist_ok=True)
    base = {**vars(args), "ray_tune": 0}

    def trial(config: dict) -> None:
        out = root / f"trial-{tune.get_context().get_trial_id()}"
        trial_args = argparse.Namespace(**{**base, **config, "out": out})
        result = train(ap, trial_args, on_evaluation=lambda rec: tune.report({**rec, "out": str(out)}))
        (out / "result.json").write_text(json.dumps(result, indent=2))

    with ray_session(args.ray or None, cpus=args.tune_workers):
        tuner = tune.Tuner(
            tune.with_resources(trial, {"cpu": 1}),
            param_space={"learning_rate": tune.loguniform(1e-4, 3e-3), "gamma": tune.choice([0.95, 0.98])},
            tune_config=tune.TuneConfig(num_samples=args.ray_tune, metric="success_rate", mode="max"),
            run_config=tune.RunConfig(name="sweep", storage_path=str(root / "tune"), verbose=0))
        grid = tuner.fit()
    trials = []
    for r in grid:
        curve = r.metrics_dataframe
        error = None if r.error is None else [ln for ln in str(r.error).splitlines() if ln.strip()][-1]
        trials.append({"config": r.config, "error": error,
                       "best_success_rate": None if curve is None or curve.empty else float(curve["success_rate"].max()),
                       "evaluations": 0 if curve is None else int(len(curve)),
                       "out": None if not r.metrics else r.metrics.get("out")})
    ok = [t for t in trials if t["best_success_rate"] is not None]
    best = max(ok, key=lambda t: t["best_success_rate"]) if ok else None
    summary = {"env": args.env, "algo": args.algo, "trials": trials, "best": best,
               "best_model": None if best is None else str(Path(best["out"]) / "best_model.zip")}
    (root / "sweep.json").write_text(json.dumps(summary, indent=2))
    print(json.dumps(summary))
    return 0 if best is not None else 1


if __name__ == "__main__":
    sys.exit(main())
