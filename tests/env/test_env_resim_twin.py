"""Re-simulation of a real-path episode in its simulation twin (issue 15,
item 5): ``wam db resim`` on a ``WAMGraspReal-v0`` record runs ``WAMGrasp-v0``
from where the real episode began with its actions and reports the
divergence of the joints and of the object. The record here is written as
the real environment writes one (wall-clock ticks from 0.05 s), of an arm
holding still away from the ready pose beside a tracked box turned 0.7 rad,
so the answer is known: nothing diverges. The alignment of two paths whose
first moves come at different times is checked on its own."""

from __future__ import annotations

import json

import numpy as np
import pytest
from rerun.chunk import RrdReader

import wam_gad
import wamctl
from wam_description import load
from wam_description.objects import OBJECTS
from wam_description.scene import table_z
from wam_env.cli import main as wam
from wam_env.resim import _first_move, _shifted, resimulate
from wam_gad.replay import trajectory_distance
from wam_gad.records import ControllerTicks, EnvSteps, TrackableTrack, TrackingFrames

Q0 = np.array([0.3, 0.6, 0.2, 1.9])     # the real arm's start: well away from the ready pose
YAW = 0.7                               # rad, the box as the cameras saw it


def test_a_real_episode_is_re_simulated_in_its_twin_and_its_divergence_reported(tmp_path, capsys):
    """``wam db resim`` on a real-path episode (issue 15, item 5): re-run in
    ``WAMGrasp-v0`` from where it began (the arm's first recorded reference, the
    object where the cameras saw it) with the same actions; the joints'
    divergence and the object's, as a table, JSON and a Rerun overlay."""
    path = tmp_path / "gad.sqlite"
    with wam_gad.Database(str(path)) as db:
        info = wam_gad.ExperimentInfo(source="real", robot="wam4", dof=4, with_hand=True, controller="pid_torque",
                                      policy="hold", object="box", env_id="WAMGraspReal-v0", env_module="wam_env",
                                      env_kwargs={"objects": "box", "backend": {"wamd": "127.0.0.1:1"}}, seed=0)
        eid = _record_real_like_episode(db, info)
        res = resimulate(eid, db)
    assert (res.twin_of, res.env_id, res.steps_run) == ("WAMGraspReal-v0", "WAMGrasp-v0", 5)
    # the twin starts where the real arm was (not at the ready pose) and holds there, as the real one did
    np.testing.assert_allclose(res.new_ticks.q[0], Q0, atol=1e-3)
    assert res.distance.max < 0.01 and res.distance.n_aligned > 0
    # the box where the cameras saw it, turned as they saw it; it stayed there in both
    o = res.object_divergence.as_dict()
    assert o["max_mm"] < 10.0 and o["max_deg"] < 1.0 and o["n"] == 6
    rrd = tmp_path / "resim.rrd"
    assert wam(["db", "--db", str(path), "resim", str(eid), "--rerun", str(rrd)]) == 0
    out = capsys.readouterr().out
    assert "object (mm)" in out and "J4 (rad)" in out
    entities = {ch.entity_path for ch in RrdReader(rrd).stream()}
    assert {"/plots/joint1/recorded", "/plots/joint1/resimulated", "/plots/object_x/recorded",
            "/world/object_path/resimulated"} <= entities
    assert wam(["db", "--db", str(path), "resim", str(eid), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["twin_of"] == "WAMGraspReal-v0" and d["object"]["n"] == 6


def test_two_paths_are_aligned_where_their_references_first_move():
    """The real clock's first command goes out late (when the policy first
    answers): the recorded ticks are shifted so that their reference leaves
    its start at the twin's instant, and both are compared from their common
    start; a path that never moves is aligned at its start."""
    def ticks(t0: float, move_at: float) -> ControllerTicks:
        t = t0 + np.arange(200) / 500.0
        q = np.zeros((200, 4))
        q[:, 0] = np.clip(t - move_at, 0.0, None)
        z = np.zeros((200, 4))
        return ControllerTicks(t=t, block=np.arange(200), mode=np.zeros(200, int), q=q, qd=z, qdes=q, qddes=z,
                               tau=z, wdes=np.full((200, 4), np.nan), wddes=np.full((200, 4), np.nan))
    real, twin = ticks(0.05, 0.35), ticks(0.002, 0.102)
    assert _first_move(real) == pytest.approx(0.352) and _first_move(twin) == pytest.approx(0.104)
    offset = _first_move(real) - _first_move(twin)
    shifted = _shifted(real, offset, twin.t[0])
    assert _first_move(shifted) == pytest.approx(_first_move(twin))
    assert trajectory_distance(shifted, _shifted(twin, 0.0, shifted.t[0])).max < 1e-9
    assert _first_move(ticks(0.0, 10.0)) is None


def _record_real_like_episode(db, info) -> int:
    """A real-path episode's record, as WAMGraspReal-v0 writes it, of an arm
    holding its pose for five zero steps beside a tracked box: 500 Hz ticks,
    100 Hz frames, the steps' actions."""
    rec = db.recorder()
    rec.begin(info)
    q0 = Q0
    k = 300
    t = 0.05 + np.arange(k) / 500.0
    q = np.tile(q0, (k, 1))
    zero, nan = np.zeros((k, 4)), np.full((k, 4), np.nan)
    rec.write(ControllerTicks(t=t, block=np.arange(k), mode=np.full(k, int(wamctl.Mode.JOINT)), q=q, qd=zero,
                              qdes=q, qddes=zero, tau=zero, wdes=nan, wddes=nan))
    f = 60
    box = OBJECTS["box"]
    p = np.tile([0.5, 0.1, table_z(load()) + box.half_height], (f, 1))
    mb = np.asarray(box.markers, float)
    quat = np.tile([np.cos(YAW / 2), 0.0, 0.0, np.sin(YAW / 2)], (f, 1))        # (w, x, y, z), as recorded
    track = TrackableTrack(name="box", marker_base=mb, tracked=np.ones(f, bool), position=p,
                           quaternion=quat, marker_actual=np.repeat((mb + p[0])[None], f, 0),
                           marker_expected=np.repeat((mb + p[0])[None], f, 0), marker_error=np.zeros((f, len(mb))))
    rec.write(TrackingFrames(t=0.05 + np.arange(f) / 100.0, frame_updated=np.ones(f, bool),
                             raw_markers=tuple(mb + p[i] for i in range(f)), trackables=(track,)))
    for s in range(5):
        a = np.zeros(6, np.float32)
        a[-2:] = -1.0                      # the hand open
        rec.write(EnvSteps.single(0.15 + 0.1 * s, a, 0.0, False, False, {"observation": np.zeros(3)}))
    rec.end(wam_gad.Outcome.ABORTED)
    return rec.experiment_id


def test_each_twin_step_lasts_as_long_as_the_real_one_ran_rounded_without_adding_up():
    """A real step's record is stamped at the last tick of its window, one
    step's time after its command: the differences are the times from each
    command to the next (the host's time between steps included), in mocap
    frames, rounded on the episode's clock."""
    from wam_env.resim import real_step_frames
    t = np.array([0.198, 0.316, 0.434, 0.552, 0.90])
    frames = real_step_frames(t, 100.0)
    np.testing.assert_array_equal(frames, [12, 11, 12, 35])
    assert frames.sum() == round(0.90 * 100) - round(0.198 * 100)    # no rounding error accumulates
    np.testing.assert_array_equal(real_step_frames(np.array([0.1, 0.1, 0.2]), 100.0), [1, 10])   # at least a frame
