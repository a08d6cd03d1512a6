"""The Recorder: incremental, transactional, crash-safe recording (issue 5,
item 3), on SQLite and PostgreSQL."""

from __future__ import annotations

import dataclasses
import json
import os
import selectors
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import sqlalchemy as sa

import wam_gad
from gad_support import CALIBRATION, TESTS_DIR, assert_ticks_equal
from wam_gad.records import cartesian_width
from wam_gad import (ControllerTicks, EnvSteps, ExperimentInfo, HandSamples, Outcome, TrackableTrack,
                     TrackingFrames)
from wam_env.resim import resimulate
from wam_gad.codec import values_equal


def ticks(k: int, n: int = 7, t0: float = 0.0, block0: int = 1, cartesian: bool = False, seed: int = 0):
    rng = np.random.default_rng(seed)
    c = cartesian_width(n)
    w = rng.normal(size=(k, c)) if cartesian else np.full((k, c), np.nan)
    return ControllerTicks(t=t0 + np.arange(k) / 500.0, block=block0 + np.arange(k),
                           mode=np.full(k, 17 if cartesian else 0), q=rng.normal(size=(k, n)),
                           qd=rng.normal(size=(k, n)), qdes=rng.normal(size=(k, n)), qddes=rng.normal(size=(k, n)),
                           wdes=w, wddes=w / 2, tau=rng.normal(size=(k, n)))


def frames(f: int, t0: float = 0.0, seed: int = 0) -> TrackingFrames:
    rng = np.random.default_rng(seed)
    base = np.array([[0.0, 0.0, 0.0], [0.05, 0.0, 0.0], [0.0, 0.04, 0.01]])
    mug = TrackableTrack(name="mug", marker_base=base, tracked=rng.random(f) > 0.2,
                         position=rng.normal(size=(f, 3)), quaternion=rng.normal(size=(f, 4)),
                         marker_actual=rng.normal(size=(f, 3, 3)), marker_expected=rng.normal(size=(f, 3, 3)),
                         marker_error=rng.random((f, 3)))
    raw = tuple(rng.normal(size=(int(m), 3)) for m in rng.integers(0, 6, f))
    return TrackingFrames(t=t0 + np.arange(f) / 100.0, frame_updated=rng.random(f) > 0.5, raw_markers=raw,
                          trackables=(mug,))


def hand(h: int, t0: float = 0.0) -> HandSamples:
    return HandSamples(t=t0 + np.arange(h) / 50.0, position=np.linspace(0, 2, 4 * h).reshape(h, 4),
                       velocity=np.full((h, 4), np.nan), strain=np.arange(3 * h, dtype=float).reshape(h, 3),
                       command=tuple("GC" if i == 1 else None for i in range(h)))


def test_every_value_written_is_read_back(url):
    info = ExperimentInfo(experiment_type="grasp", description="top grasp", source="real", robot="wam7", dof=7,
                          with_hand=True, robot_config={"hand": "BH8-280"}, controller="joint-pid",
                          gains={"kp": [900.0] * 7}, control_rate_hz=500.0, policy="scripted", object="mug",
                          calibration=CALIBRATION, extra={"operator": "JB"})
    with wam_gad.Database(url) as db:
        rec = db.recorder(background=False)
        eid = rec.begin(info)
        parts = [ticks(300, cartesian=False), ticks(200, t0=0.6, block0=301, cartesian=True, seed=1)]
        for p in parts:
            rec.write(p)
        rec.write(frames(30))
        rec.flush()  # a second batch of frames goes into another transaction
        rec.write(frames(20, t0=0.3, seed=2))
        rec.write(hand(12))
        obs = {"q": np.arange(7.0), "grip": np.float32(0.5), "flags": (True, 3)}
        rec.set_initial_observation(obs)
        rec.write(EnvSteps(t=[0.1, 0.2], action=(np.ones(7), np.zeros(7, np.float32)), reward=[-1.0, 0.5],
                           terminated=[False, True], truncated=[False, False], observation=(obs, obs)))
        report = rec.end(Outcome.SUCCESS)
        assert (report.n_ticks, report.n_tracking, report.n_hand, report.n_steps) == (500, 50, 12, 2)
        assert report.final

        ep = db.load_episode(eid)
    assert ep.record.outcome is Outcome.SUCCESS and ep.record.ended_at is not None
    assert ep.info.calibration is not None and ep.info.calibration.uuid == CALIBRATION.uuid
    for f in CALIBRATION.__dataclass_fields__:
        if f != "created_at":
            assert values_equal(getattr(ep.info.calibration, f), getattr(CALIBRATION, f)), f
    for f in ("experiment_type", "description", "source", "robot", "dof", "gains", "policy", "object", "extra", "uuid"):
        assert getattr(ep.info, f) == getattr(info, f), f
    assert_ticks_equal(ep.ticks, ControllerTicks.concat(parts))
    both = [frames(30), frames(20, t0=0.3, seed=2)]
    assert values_equal(ep.tracking.t, np.concatenate([b.t for b in both]))
    assert all(values_equal(a, b) for a, b in zip(ep.tracking.raw_markers, both[0].raw_markers + both[1].raw_markers))
    mug = ep.tracking.trackables[0]
    for f in ("tracked", "position", "quaternion", "marker_actual", "marker_expected", "marker_error"):
        assert values_equal(getattr(mug, f), np.concatenate([getattr(b.trackables[0], f) for b in both])), f
    h = hand(12)
    assert values_equal(ep.hand.position, h.position) and ep.hand.command == h.command
    assert np.isnan(ep.hand.velocity).all()
    assert values_equal(ep.steps.observation[1], obs) and values_equal(ep.initial_observation, obs)
    assert values_equal(ep.steps.action[1], np.zeros(7, np.float32))  # dtype kept


def test_flushes_happen_in_the_background_and_the_experiment_stays_incomplete_until_closed(url):
    with wam_gad.Database(url) as db, wam_gad.Database(url) as reader:
        rec = db.recorder(flush_interval=0.1)
        eid = rec.begin(ExperimentInfo(robot="wam4"))
        assert reader.experiment(eid).outcome is Outcome.INCOMPLETE  # committed at begin
        rec.write(ticks(250, n=4))
        for _ in range(200):  # bounded wait for the flusher thread (no timing assertion)
            r = reader.experiment(eid)
            if r.n_ticks:
                break
            time.sleep(0.05)
        assert (r.n_ticks, r.outcome, r.ended_at, r.info.dof) == (250, Outcome.INCOMPLETE, None, 4)
        with reader.reading() as conn:  # the count committed with the rows is the number of rows
            assert conn.execute(sa.text("SELECT COUNT(*) FROM controller_tick")).scalar() == 250
        rec.end(Outcome.FAILURE)
        r = reader.experiment(eid)
        assert r.outcome is Outcome.FAILURE and r.ended_at is not None


def test_a_recorder_left_by_an_exception_is_closed_aborted(url):
    with wam_gad.Database(url) as db:
        with pytest.raises(RuntimeError, match="boom"):
            with db.recorder(background=False) as rec:
                eid = rec.begin(ExperimentInfo())
                rec.write(ticks(10, n=4))
                raise RuntimeError("boom")
        r = db.experiment(eid)
        assert (r.outcome, r.n_ticks) == (Outcome.ABORTED, 10)


def test_misuse_and_malformed_records_are_refused_naming_the_field(url):
    with wam_gad.Database(url) as db:
        rec = db.recorder(background=False)
        with pytest.raises(wam_gad.RecorderError, match="begin"):
            rec.write(ticks(1))
        rec.begin(ExperimentInfo(dof=4))
        with pytest.raises(wam_gad.RecordError, match="7 joints, but experiment .* has 4"):
            rec.write(ticks(3, n=7))
        with pytest.raises(wam_gad.RecordError, match=r"ControllerTicks.qd: has 2 rows, expected 3"):
            ControllerTicks(t=[0, 1, 2], block=[1, 2, 3], mode=[0, 0, 0], q=np.zeros((3, 4)), qd=np.zeros((2, 4)),
                            qdes=np.zeros((3, 4)), qddes=np.zeros((3, 4)), wdes=np.zeros((3, 4)),
                            wddes=np.zeros((3, 4)), tau=np.zeros((3, 4)))
        with pytest.raises(wam_gad.RecordError, match=r"wdes: 6 columns, expected 4 \(the Cartesian set point of a 4-joint arm"):
            ControllerTicks(t=[0], block=[1], mode=[0], q=np.zeros((1, 4)), qd=np.zeros((1, 4)),
                            qdes=np.zeros((1, 4)), qddes=np.zeros((1, 4)), wdes=np.zeros((1, 6)),
                            wddes=np.zeros((1, 4)), tau=np.zeros((1, 4)))
        with pytest.raises(wam_gad.RecordError, match="missing keys .*'tau'"):
            ControllerTicks.from_mapping({k: v for k, v in ticks(2, n=4).as_mapping().items() if k != "tau"})
        with pytest.raises(wam_gad.RecordError, match="cannot store a value of type object"):
            rec.write(EnvSteps.single(0.0, object(), 0.0, False, False, np.zeros(2)))
        with pytest.raises(wam_gad.RecordError, match="outcome must be one of"):
            rec.end("great")
        rec.end(Outcome.ABORTED)
        with pytest.raises(wam_gad.RecorderError, match="ended"):
            rec.write(ticks(1, n=4))


def test_records_own_their_data(url):
    """A producer that reuses its buffer for the next step cannot change
    what it already handed over (the C++ core and the UDP receiver do)."""
    buf = ticks(5, n=4).as_mapping()
    buf = {k: np.array(v) for k, v in buf.items()}
    tk = ControllerTicks.from_mapping(buf)
    buf["q"][:] = 123.0
    assert not (tk.q == 123.0).any()
    with pytest.raises(ValueError):
        tk.q[0, 0] = 1.0  # read-only


@pytest.mark.processes
def test_every_batch_reads_its_fields_by_name_and_compares_by_content():
    """Each batch type is read as an environment's info is (``batch["field"]``,
    its dataclass fields as ``keys()``), and equal batches compare equal, NaN included."""
    for batch, other in ((ticks(3), ticks(3, seed=1)), (frames(2), frames(2, seed=1)), (hand(2), hand(2, t0=1.0)),
                         (EnvSteps.single(0.0, np.zeros(2), 0.0, False, False, np.ones(2)),
                          EnvSteps.single(0.0, np.zeros(2), 1.0, False, False, np.ones(2)))):
        names = tuple(f.name for f in dataclasses.fields(batch))
        assert batch.keys() == names and all(batch[k] is getattr(batch, k) or k == "trackables" for k in names)
        assert batch == type(batch)(**{k: getattr(batch, k) for k in names}) and batch != other
    with pytest.raises(KeyError, match="HandSamples has no field 'strains'; its fields: t, position"):
        hand(1)["strains"]


def test_the_recorder_and_database_work_without_gymnasium():
    """The real-robot path must not need Gymnasium."""
    code = ("import sys, wam_gad; from wam_gad import Recorder, Database; "
            "assert 'gymnasium' not in sys.modules, 'gymnasium imported'; print('ok')")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "ok"


@pytest.mark.processes
def test_sigkill_mid_episode_leaves_every_flushed_sample_readable_and_marked_incomplete(url):
    """Kill -9 a process recording an episode: all it committed (at most one
    flush interval back) is there, consistent and correct, and the episode
    says `incomplete`."""
    wam_gad.Database(url).close()  # create the schema first, so the child only records
    child = subprocess.Popen([sys.executable, str(TESTS_DIR / "gad_record_child.py"), url],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, bufsize=0)
    reports: list[dict] = []
    sel = selectors.DefaultSelector()
    sel.register(child.stdout, selectors.EVENT_READ)
    buf = b""
    deadline = time.monotonic() + 60.0  # bound; the child reports about every 0.2 s
    try:
        while len(reports) < 3 and time.monotonic() < deadline and child.poll() is None:
            if sel.select(timeout=1.0):
                buf += os.read(child.stdout.fileno(), 65536)
                *lines, buf = buf.split(b"\n")
                reports += [json.loads(x) for x in lines if x.strip()]
    finally:
        child.send_signal(signal.SIGKILL)
        child.wait(timeout=30)
        sel.close()
    assert child.returncode == -signal.SIGKILL
    assert len(reports) >= 3, f"child produced {len(reports)} flush reports: {child.stderr.read().decode()}"
    last = reports[-1]
    assert last["n_ticks"] > reports[0]["n_ticks"] > 0  # it was flushing incrementally

    with wam_gad.Database(url) as db:
        (rec,) = db.experiments()
        assert (rec.outcome, rec.ended_at) == (Outcome.INCOMPLETE, None)
        assert rec.n_ticks >= last["n_ticks"] and rec.n_steps >= last["n_steps"]  # nothing committed is lost
        with db.reading() as conn:
            n, lo, hi = conn.execute(sa.text("SELECT COUNT(*), MIN(i), MAX(i) FROM controller_tick")).one()
            n_steps = conn.execute(sa.text("SELECT COUNT(*) FROM env_step")).scalar()
        assert (n, lo, hi) == (rec.n_ticks, 0, rec.n_ticks - 1)  # counts match rows: no torn flush
        assert n_steps == rec.n_steps
        ep = db.load_episode(rec.id)
        assert np.array_equal(ep.ticks.block, np.arange(1, rec.n_ticks + 1))  # no gap, in order
        # and the samples are right: re-simulating the stored seed and actions reproduces them
        res = resimulate(rec.id, db, env_overrides={"step_sleep_s": 0.0})
        assert res.distance is not None and res.distance.n_aligned >= rec.n_ticks - 10
        assert res.distance.max == 0.0


def test_nothing_is_written_for_an_unstarted_recorder(url):
    with wam_gad.Database(url) as db:
        db.recorder()
        assert db.experiments() == []
