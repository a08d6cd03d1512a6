"""Child process for the kill test: records one endless episode of the test
environment and prints a JSON line after every committed flush, until the
parent kills it. Usage: python gad_record_child.py DATABASE_URL"""

from __future__ import annotations

import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import gymnasium as gym  # noqa: E402

import gad_testenv  # noqa: E402
import wam_gad  # noqa: E402


def report(r) -> None:
    print(json.dumps({"experiment_id": r.experiment_id, "n_ticks": r.n_ticks, "n_steps": r.n_steps,
                      "n_tracking": r.n_tracking, "n_hand": r.n_hand}), flush=True)


def main() -> None:
    env = wam_gad.RecordEpisodes(
        gym.make(gad_testenv.ENV_ID, step_sleep_s=0.002, goal_tolerance=-1.0, max_episode_steps=10 ** 7),
        db=sys.argv[1],
        experiment_type="kill-test", policy="goal", flush_interval=0.2, on_flush=report)
    env.reset()
    while True:
        env.step(env.unwrapped.goal)


if __name__ == "__main__":
    main()
