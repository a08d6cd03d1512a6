#!/usr/bin/env python
"""Parity of the two paths (issue 15, item 4): the same commands through the
simulated arm in process and through wamd + the puck emulator.

Each experiment is run on both arms of the one arm contract:

- ``sim``: :class:`wam_env.simulated_arm.SimulatedArm` — the compiled
  controller and MuJoCo in one call per tick (``wam_env.sim.SimArm``);
- ``wamd``: :class:`wam_bridge.arm.WamdArm` — UDP to ``wamd``, which runs the
  same controller on CAN (cannelloni on loopback) to the puck emulator's
  MuJoCo arm (``wam_lab.emulated_wamd.EmulatedWamd``: the compiled emulator,
  ``wamemu``, host-paced; ``--emulator python`` for the Python one).

Same description, gains (Table B.3), estimator (backward Euler), inertial
feed-forward (wamd's default), 500 Hz control and 2 kHz physics on both. What differs by design, and is measured
alone: the in-process plant applies a tick's torque one tick late
(``Disturbances.latency``) where wamd's arrive within the tick, so ``sim`` runs
with that latency off and ``sim+latency`` (the environments' default) is shown
beside it; wamd's command reaches the arm at its next tick (the logs are
aligned at the first tick whose reference moved).

Experiments: the §2.5 joint moves (J1 by 1 rad at 1 rad/s², a trapezoid at
0.5 rad/s and a triangle at 1 rad/s: Figs. 2.10, 2.11), a four-joint move,
and a 2 s hold. Per experiment: the joints' RMS and largest difference
(measured encoder positions, tick by tick) and the tool's largest position
difference (forward kinematics of those joints). The grasp's agreement of
WAMGrasp-v0 and WAMGraspReal-v0 is ``wam db resim`` on recorded real-path
episodes (README): a twin whose recorded actions run out before its episode
ends is an abort, counted as not a success. The CAN misses are wamd's own
count at a hold (its overruns, whose deadlines send no request at all, the
misses at ticks wamd itself asked late, the emulator's reply tail and the
machine's floor in the same seconds beside them); the latency is
``bench_latency.py``'s. Both are measured for the compiled emulator (ours) and
the Python one (the peer) side by side; the CAN misses also for the compiled
emulator polling for requests instead of asleep between them (``ours_polling``,
``EmulatorConfig.busy_poll``: as a real puck answers at once).

Run: .venv/bin/python scripts/bench_parity.py [--plot parity.png]   (last line: one JSON object)
"""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

import wamctl
from wam_bridge.arm import ArmLog, Arrival
from wam_bridge.arm.wamd_arm import WamdArm, WamdArmConfig
from wam_description import load
from wam_description.urdf import to_urdf
from wam_env.cli import HelpFormatter, OneLineParser
from wam_env.sim import Disturbances, SimArm, SimConfig
from wam_env.simulated_arm import SimulatedArm
from wam_lab.emulated_wamd import EmulatedWamd, EmulatedWamdConfig
from wam_bridge.wamd import WamdConfig, installed_executable

Q_START = np.array([0.0, 0.4, 0.0, 1.6])   # bench_tracking's bent, non-singular pose
GOALS = {"joint_rms_rad": 0.001, "tool_max_mm": 2.0}


@dataclass(frozen=True)
class Experiment:
    name: str
    delta: np.ndarray        # rad, from Q_START
    v: np.ndarray            # rad/s per joint
    a: np.ndarray            # rad/s² per joint
    seconds: float           # logged from the move's start


EXPERIMENTS = (
    Experiment("J1 trapezoid 0.5 rad/s (Fig. 2.10)", np.array([1.0, 0, 0, 0]), np.array([0.5, 1, 1, 1]),
               np.ones(4), 3.5),
    Experiment("J1 triangle 1 rad/s (Fig. 2.11)", np.array([1.0, 0, 0, 0]), np.array([1.0, 1, 1, 1]),
               np.ones(4), 3.0),
    Experiment("four joints", np.array([0.3, -0.3, 0.4, -0.5]), np.full(4, 0.6), np.full(4, 1.5), 2.5),
    Experiment("hold 2 s", np.zeros(4), np.ones(4), np.ones(4), 2.0),
)


def run_experiment(arm, exp: Experiment) -> ArmLog:
    """From rest at Q_START, the move; the log from the tick its reference left the start."""
    arm.move_to(Q_START, np.full(4, 1.0), np.full(4, 2.0), Arrival(tolerance=0.002, still=0.02))
    arm.run(0.5)
    if exp.delta.any():
        arm.move_joints([Q_START + exp.delta], exp.v, exp.a)
    else:
        arm.hold()
    log = arm.run(exp.seconds + 0.2)
    moved = np.flatnonzero(np.abs(log.q_des - log.q_des[0]).max(axis=1) > 1e-9)
    start = int(moved[0]) - 1 if exp.delta.any() and len(moved) else 0
    n = int(round(exp.seconds / arm.dt))
    out = log.select(slice(start, start + n))
    gaps = int(np.sum(np.diff(out.block) != 1))
    if gaps:   # a lost feedback packet would shift every later row against the other path's
        raise RuntimeError(f"{exp.name}: {gaps} gaps in the control-cycle count; run again")
    return out


def compare(a: ArmLog, b: ArmLog, model, data) -> dict[str, float]:
    n = min(len(a), len(b))
    dq = a.q[:n] - b.q[:n]
    tool = lambda q: np.array([wamctl.tool_pose(model, data, row)[0] for row in q])   # noqa: E731
    dp = np.linalg.norm(tool(a.q[:n]) - tool(b.q[:n]), axis=1)
    return {"joint_rms_rad": float(np.sqrt(np.mean(dq ** 2))), "joint_max_rad": float(np.abs(dq).max()),
            "tool_max_mm": float(1e3 * dp.max()), "ticks": n}


def sim_arm(latency: bool) -> SimulatedArm:
    """wamd's controller settings: its default inertial feed-forward (``--inertia-ff 1``) too."""
    return SimulatedArm(SimArm(SimConfig(physics_hz=2000.0, inertia_ff=True, disturbances=Disturbances(latency=latency))))


# the CAN-miss holds' emulators: (EmulatedWamdConfig.emulator_kind, EmulatorConfig.busy_poll). Beside
# the compiled one asleep between requests, the same polling for them in 1 µs waits (a real puck
# answers at once): whether the misses left are its thread's wake-ups or the machine's stops
CAN_KINDS = {"compiled": ("compiled", False), "compiled_polling": ("compiled", True), "python": ("python", False)}


def can_misses(rate: float, seconds: float, busy: int = 0, emulator: str = "compiled",
               busy_poll: bool = False) -> dict[str, float]:
    """wamd holding the emulated arm for ``seconds`` at ``rate``, with ``busy``
    processes spinning beside it: the share of ticks with a position reply
    missing (wamd's own count), and the share of ticks missed where wamd
    itself asked with under a quarter period left for the replies (it woke
    or ran late: the host's, whatever answers), both per tick; and the
    machine's floor in the same seconds (``wamemu --probe`` beside them)."""
    cfg = EmulatedWamdConfig(emulator_kind=emulator)
    cfg.emulator = dataclasses.replace(cfg.emulator, busy_poll=busy_poll)
    cfg.wamd = dataclasses.replace(cfg.wamd, rate_hz=rate, can_timeout_ticks=int(0.5 * rate))
    spinners = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(busy)]
    try:
        with EmulatedWamd(cfg) as rig, WamdArm(WamdArmConfig(address=rig.address)) as arm:
            arm.hold()
            first = _stats(rig)
            before = rig.emulator.reply_timing()   # its log is a ring: the hold's rows come after these
            # the machine's floor in the same seconds: a bare real-time thread below both (priority 30)
            probe = _start_probe(rate, seconds, priority=30)
            arm.run(seconds)
            last = _stats(rig)
            floor = _probe_result(probe, seconds)
            timing = rig.emulator.reply_timing()
            if len(before):
                timing = timing[timing[:, 0] > before[:, 0].max()]
    finally:
        for p in spinners:
            p.kill()
            p.wait()
    ticks = last["ticks"] - first["ticks"]
    late = last["can_misses_late_ask"] - first["can_misses_late_ask"]
    return {"ticks": ticks, "misses": last["can_misses"] - first["can_misses"], "late_ask": late,
            "overruns": last["overruns"] - first["overruns"],
            "pct": 100.0 * (last["can_misses"] - first["can_misses"]) / max(ticks, 1),
            "late_ask_pct": 100.0 * late / max(ticks, 1), "floor_pct": floor["over_budget_pct"],
            **_reply_tail(timing, rate)}


def _reply_tail(timing: np.ndarray, rate: float) -> dict:
    """The emulator's side of the misses, from its reply-timing log (arrival at
    its socket, read, replied, ...): its answer's p99 and largest time from
    arrival, and the share of requests answered more than half a period after
    they arrived (late for a request wamd sent on time)."""
    t = timing[timing[:, 0] > 0]
    if not len(t):
        raise RuntimeError("the emulator logged no position request during the hold")
    lat = t[:, 2] - t[:, 0]
    return {"reply_ms_p99": 1e3 * float(np.percentile(lat, 99)), "reply_ms_max": 1e3 * float(lat.max()),
            "reply_slow_pct": 100.0 * float(np.mean(lat > 0.5 / rate))}


def machine_floor(rate: float, seconds: float) -> dict:
    """``wamemu --probe``: how late this machine wakes a real-time thread at
    ``rate``, and the share of ticks later than wamd's reply budget (3/4 of a
    period): a tick it misses whatever answers its request."""
    return _probe_result(_start_probe(rate, seconds), seconds)


def _start_probe(rate: float, seconds: float, priority: int = 40) -> subprocess.Popen:
    """``wamemu --probe`` running (priority 40: the emulator's)."""
    return subprocess.Popen([str(installed_executable("wamemu")), "--probe", str(seconds), "--rate", str(rate),
                             "--priority", str(priority)], stdout=subprocess.PIPE, text=True)


def _probe_result(probe: subprocess.Popen, seconds: float) -> dict:
    out = probe.communicate(timeout=seconds + 30)[0]
    if probe.returncode != 0:
        raise RuntimeError(f"wamemu --probe exited with {probe.returncode}")
    return json.loads(out)


def _stats(rig) -> dict:
    """wamd's next once-a-second stats line."""
    n = len(rig.wamd.stats)
    end = time.monotonic() + 5.0
    while len(rig.wamd.stats) <= n:
        if time.monotonic() > end:
            raise RuntimeError("wamd printed no stats line for 5 s")
        time.sleep(0.05)
    return rig.wamd.stats[-1]


def grasp_agreement(objects: tuple[str, ...], seeds: int, keep_db: str | None = None) -> dict:
    """The scripted grasp through WAMGraspReal-v0 on the emulated lab (wamd,
    the hand on its pty, NatNet), each episode recorded and re-simulated in
    WAMGrasp-v0 from its start with its actions: the outcomes' agreement and
    the joints' and the object's divergence, for the twin as recorded (the
    environment's controller="full") and for one running wamd's settings
    (controller="wamd")."""
    import gymnasium as gym
    import wam_env  # noqa: F401  (registers the environments)
    import wam_gad
    from wam_env.resim import resimulate
    from wam_env.scripted import ScriptedGrasp
    from wam_gad.gym_wrapper import RecordEpisodes
    from wam_lab import EmulatedLabProcess, LabConfig
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        db = keep_db or str(Path(tmp) / "gad.sqlite")
        for obj in objects:
            with EmulatedLabProcess(LabConfig(objects=(obj,), with_wamd=True, seed=0)) as lab:
                a = lab.addresses()
                cal = Path(tmp) / f"calibration-{obj}.json"
                subprocess.run([sys.executable, "-m", "wam_env.cli", "calibrate", "--wamd", a["wamd"], "--natnet",
                                a["natnet"], "--unicast", "--frames", "5", "--settle", "0.2", "--out", str(cal),
                                "--quiet"], check=True, timeout=300)
                env = RecordEpisodes(gym.make("WAMGraspReal-v0", objects=obj, calibration=str(cal),
                                              operator=lab.operator,
                                              backend=dict(wamd=a["wamd"], hand_port=a["hand_port"],
                                                           natnet=a["natnet"], natnet_multicast=False)),
                                     db=db, policy="scripted")
                policy = ScriptedGrasp(env.unwrapped)
                for seed in range(seeds):
                    obs, info = env.reset(seed=seed)
                    policy.reset(info)
                    steps = 0
                    for steps in range(1, 151):
                        obs, _, terminated, truncated, info = env.step(policy(obs, info))
                        if info["is_success"] or terminated or truncated:
                            break
                    rows.append({"object": obj, "seed": seed, "experiment": env.experiment_id, "steps": steps,
                                 "real": bool(info["is_success"])})
                    print(f"  {obj} seed {seed}: real path {'success' if rows[-1]['real'] else 'failure'} "
                          f"in {steps} steps", flush=True)
                env.close()
        with wam_gad.Database(db) as d:
            for r in rows:
                # the real step's length, command to command (dt and the host's time between steps)
                ep = d.load_episode(r["experiment"])
                gaps = np.diff(ep.steps.t)
                r["step_s"] = float(np.median(gaps)) if len(gaps) else float("nan")
                # the ticks wamd skipped (late CAN replies): a skipped tick does not advance its
                # reference, so the real move runs slower than its twin's by as many
                tick = float(np.median(np.diff(ep.ticks.t)))          # wamd's period
                span = float(ep.ticks.t[-1] - ep.ticks.t[0])
                r["ticks_missing_pct"] = 100.0 * (1.0 - len(ep.ticks) / (span / tick + 1.0))
                for twin, overrides in (("twin", {}), ("twin_wamd", {"controller": "wamd"})):
                    res = resimulate(r["experiment"], d, record=True, env_overrides=overrides)
                    outcome = d.experiment(res.replay_experiment_id).outcome
                    r[twin] = {"success": getattr(outcome, "value", outcome) == wam_gad.Outcome.SUCCESS.value,
                               "joint_rms_rad": float(res.distance.rms),
                               "object_rms_mm": (res.object_divergence.as_dict()["rms_mm"]
                                                 if res.object_divergence else None)}
    agree = {t: float(np.mean([r["real"] == r[t]["success"] for r in rows])) if rows else None
             for t in ("twin", "twin_wamd")}
    return {"rows": rows, "agreement": agree}


def main() -> None:
    ap = OneLineParser(description=__doc__, formatter_class=HelpFormatter)
    ap.add_argument("--plot", default=None, metavar="PNG", help="also plot J1 of each path, and their difference")
    ap.add_argument("--objects", nargs="+", default=["box", "cylinder", "sphere"], help="objects of the grasp part")
    ap.add_argument("--grasp-seeds", type=int, default=3, help="scripted grasps per object through the lab (0: none)")
    ap.add_argument("--can-seconds", type=float, default=10.0, help="hold per CAN-miss measurement")
    ap.add_argument("--latency-samples", type=int, default=100, help="torque commands per rate (bench_latency)")
    ap.add_argument("--db", default=None, help="keep the grasp episodes in this SQLite file (default: a temporary one)")
    ap.add_argument("--emulator", choices=("compiled", "python"), default="compiled",
                    help="the puck emulator behind wamd for the moves (CAN misses and latency: both)")
    args = ap.parse_args()
    robot = load("wam4")
    model = wamctl.ArmModel.from_urdf_xml(to_urdf(robot))
    data = wamctl.ArmData(model)
    cfg = EmulatedWamdConfig(emulator_kind=args.emulator)
    cfg.emulator = dataclasses.replace(cfg.emulator, timestep=0.0005)   # 2 kHz, as the in-process plant
    logs: dict[str, dict[str, ArmLog]] = {e.name: {} for e in EXPERIMENTS}
    with EmulatedWamd(cfg) as rig, WamdArm(WamdArmConfig(address=rig.address)) as wamd_arm:
        arms = {"sim": sim_arm(False), "sim+latency": sim_arm(True), "wamd": wamd_arm}
        for exp in EXPERIMENTS:
            for name, arm in arms.items():      # side by side, experiment by experiment
                logs[exp.name][name] = run_experiment(arm, exp)
        snap = rig.emulator.snapshot()

    rows, worst = [], {"joint_rms_rad": 0.0, "joint_max_rad": 0.0, "tool_max_mm": 0.0}
    worst_lat = dict(worst)
    print("each path's own tracking error (measured − reference), RMS and largest over the joints:")
    for exp in EXPERIMENTS:
        own = {k: v.q - v.q_des for k, v in logs[exp.name].items()}
        print(f"  {exp.name:38s} " + "   ".join(f"{k} {1e3 * np.sqrt(np.mean(e ** 2)):.3f}/{1e3 * np.abs(e).max():.3f} mrad"
                                              for k, e in own.items()))
    print()
    print(f"{'experiment':38s} {'pair':18s} {'joint RMS':>10s} {'joint max':>10s} {'tool max':>9s}")
    for exp in EXPERIMENTS:
        for other in ("sim", "sim+latency"):
            c = compare(logs[exp.name]["wamd"], logs[exp.name][other], model, data)
            rows.append((exp.name, other, c))
            target = worst if other == "sim" else worst_lat
            for k in target:
                target[k] = max(target[k], c[k])
            print(f"{exp.name:38s} wamd vs {other:10s} {c['joint_rms_rad']:8.5f} rad {c['joint_max_rad']:8.5f} rad "
                  f"{c['tool_max_mm']:6.2f} mm")
    print(f"\nemulator: {snap.position_requests} position requests, {snap.late_requests} answered too late, "
          f"{snap.host_pauses} waits for wamd (physics {snap.lag_s:.3f} s behind the wall clock)")
    print("goals: joint RMS <= 0.001 rad, tool <= 2 mm (issue 15)")

    if args.plot:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        fig, axes = plt.subplots(2, len(EXPERIMENTS), figsize=(4.5 * len(EXPERIMENTS), 6), sharex="col")
        for k, exp in enumerate(EXPERIMENTS):
            ls = logs[exp.name]
            j = int(np.argmax(np.abs(exp.delta))) if exp.delta.any() else 1
            for name, style in (("sim", "-"), ("sim+latency", ":"), ("wamd", "--")):
                t = np.arange(len(ls[name])) * 0.002
                axes[0, k].plot(t, ls[name].q[:, j], style, label=name)
                if name != "wamd":
                    n = min(len(ls[name]), len(ls["wamd"]))
                    axes[1, k].plot(t[:n], 1e3 * (ls["wamd"].q[:n, j] - ls[name].q[:n, j]), style,
                                    label=f"wamd − {name}")
            axes[0, k].set_title(f"{exp.name}: J{j + 1}", fontsize=9)
            axes[0, k].set_ylabel("rad")
            axes[1, k].set_ylabel("mrad")
            axes[1, k].set_xlabel("s from the move's start")
            axes[0, k].legend(fontsize=7)
            axes[1, k].legend(fontsize=7)
        fig.tight_layout()
        fig.savefig(args.plot, dpi=110)
        print(f"plot: {args.plot}")

    print("\nCAN position replies missing (wamd's count, a hold): the compiled emulator asleep between requests "
          "and polling for them (as a real puck answers at once), beside the Python one:")
    cases = {"500hz": (500.0, 0), "1khz": (1000.0, 0), "loaded": (500.0, 2)}
    can = {(case, k): can_misses(rate, args.can_seconds, busy, *CAN_KINDS[k])
           for case, (rate, busy) in cases.items() for k in CAN_KINDS}
    for (case, k), c in can.items():
        print(f"  {case:7s} {k:15s} {c['misses']:5d} of {c['ticks']:6d} ticks  {c['pct']:.3f} %   "
              f"({c['late_ask']} of them asked late by wamd itself; {c['overruns']} overruns); the emulator answered "
              f"in {c['reply_ms_p99']:.3f} ms p99, {c['reply_ms_max']:.3f} max, {c['reply_slow_pct']:.3f} % of "
              f"requests after half a period; a bare real-time thread beside them woke past the budget on "
              f"{c['floor_pct']:.3f} % of its ticks")
    from bench_latency import run as latency_run   # the sibling benchmark (scripts/ is on the path)
    rng = np.random.default_rng(0)
    lat = {(r, k): latency_run(r, args.latency_samples, rng, k) for r in (500.0, 1000.0) for k in ("compiled", "python")}
    for (r, k), v in lat.items():
        print(f"  latency at {r:.0f} Hz, {k:8s}: p50 {v['p50_ms']:.3f} ms, p99 {v['p99_ms']:.3f} ms "
              f"(goal {v['goal_p99_ms']:.3f})")
    floor = {r: machine_floor(r, args.can_seconds) for r in (500.0, 1000.0)}
    for r, f in floor.items():
        print(f"  this machine at {r:.0f} Hz: a bare SCHED_FIFO thread woke past wamd's reply budget "
              f"({f['budget_ms']:.2f} ms) on {f['over_budget_pct']:.3f} % of its ticks (late p99 {f['late_ms_p99']:.3f}, "
              f"max {f['late_ms_max']:.3f} ms): the misses no emulator can avoid here")
    side = lambda d, key, field: {"ours": round(d[key, "compiled"][field], 4),   # noqa: E731
                                  **({"ours_polling": round(d[key, "compiled_polling"][field], 4)}
                                     if (key, "compiled_polling") in d else {}),
                                  "peer": round(d[key, "python"][field], 4)}

    grasp = {"rows": [], "agreement": None}
    if args.grasp_seeds > 0:
        print("\nthe scripted grasp through the real path, re-simulated in its twin:")
        grasp = grasp_agreement(tuple(args.objects), args.grasp_seeds, args.db)
        mark = lambda ok: "ok" if ok else "--"   # noqa: E731
        print(f"  {'':53s} {'real':>4s}   {'twin as recorded (full)':>36s}   {'twin with wamd settings':>36s}")
        for r in grasp["rows"]:
            cells = [f"{mark(r[t]['success'])} joints {r[t]['joint_rms_rad']:.4f} rad, object "
                     f"{'-' if r[t]['object_rms_mm'] is None else round(r[t]['object_rms_mm'], 1)} mm"
                     for t in ("twin", "twin_wamd")]
            print(f"  {r['object']:8s} seed {r['seed']} ({r['steps']:3d} st, {1e3 * r['step_s']:3.0f} ms, "
                  f"{r['ticks_missing_pct']:4.1f} % ticks missed) {mark(r['real']):>4s}   {cells[0]:>36s}   {cells[1]:>36s}")
        print(f"  outcome agreement: as recorded {grasp['agreement']['twin']:.2f}, with wamd's settings "
              f"{grasp['agreement']['twin_wamd']:.2f}")

    print(json.dumps({"joint_rms_rad": {"ours": round(worst["joint_rms_rad"], 6), "goal": GOALS["joint_rms_rad"]},
                      "joint_max_rad": round(worst["joint_max_rad"], 6),
                      "tool_max_mm": {"ours": round(worst["tool_max_mm"], 3), "goal": GOALS["tool_max_mm"]},
                      "grasp_agreement": grasp["agreement"] and {k: round(v, 3) for k, v in grasp["agreement"].items()},
                      "grasp_joint_rms_rad_median": ({t: round(float(np.median([r[t]["joint_rms_rad"]
                                                                                for r in grasp["rows"]])), 4)
                                                      for t in ("twin", "twin_wamd")} if grasp["rows"] else None),
                      "real_path_success": (round(float(np.mean([r["real"] for r in grasp["rows"]])), 3)
                                            if grasp["rows"] else None),
                      "real_step_s_median": (round(float(np.median([r["step_s"] for r in grasp["rows"]])), 3)
                                             if grasp["rows"] else None),
                      "real_ticks_missing_pct": ([round(r["ticks_missing_pct"], 2) for r in grasp["rows"]]
                                                 if grasp["rows"] else None),
                      "can_miss_pct_500hz": side(can, "500hz", "pct"), "can_miss_pct_1khz": side(can, "1khz", "pct"),
                      "can_miss_pct_loaded": side(can, "loaded", "pct"),
                      "can_miss_late_ask_pct": {case: side(can, case, "late_ask_pct") for case in cases},
                      "reply_slow_pct": {case: side(can, case, "reply_slow_pct") for case in cases},
                      "machine_floor_beside_pct": {case: side(can, case, "floor_pct") for case in cases},
                      "reply_ms_max": {case: side(can, case, "reply_ms_max") for case in cases},
                      "overruns": {f"{case}_{k}": c["overruns"] for (case, k), c in can.items()},
                      "machine_floor_pct": {f"{r:.0f}hz": round(f["over_budget_pct"], 4) for r, f in floor.items()},
                      "latency_ms_p99_500hz": side(lat, 500.0, "p99_ms"),
                      "latency_ms_p99_1khz": side(lat, 1000.0, "p99_ms"),
                      "with_sim_latency": {k: round(v, 6) for k, v in worst_lat.items()},
                      "emulator": args.emulator, "peer": "python emulator (CAN misses, latency)",
                      "late_requests": snap.late_requests, "host_pauses": snap.host_pauses,
                      "grasps": len(grasp["rows"]),
                      "experiments": {f"{n}|{o}": {k: round(v, 6) for k, v in c.items()} for n, o, c in rows}}))


if __name__ == "__main__":
    main()
