"""Re-simulation of a real-path episode in its simulation twin (issue 15,
item 5): ``wam db resim`` on a ``WAMGraspReal-v0`` record runs ``WAMGrasp-v0``
from where the real episode began with its actions and reports the
divergence of the joints and of the object. The record here is written as
the real environment writes one (wall-clock ticks from 0.05 s, the first
command late), of an arm holding still beside a tracked box, so the answer
is known: nothing diverges."""

from __future__ import annotations

import json

import numpy as np
from rerun.chunk import RrdReader

import wam_gad
import wamctl
from wam_description import load
from wam_description.objects import OBJECTS
from wam_description.scene import table_z
from wam_env.cli import main as wam
from wam_env.resim import resimulate
from wam_gad.records import ControllerTicks, EnvSteps, TrackableTrack, TrackingFrames


def test_a_real_episode_is_re_simulated_in_its_twin_and_its_divergence_reported(tmp_path, capsys):
    """``wam db resim`` on a real-path episode (issue 15, item 5): re-run in
    ``WAMGrasp-v0`` from where it began (the arm's first recorded joints, the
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
    # the arm held still in both: the joints agree to the controller's hold; the box stayed where it stood
    assert res.distance.max < 0.01 and res.distance.n_aligned > 0
    o = res.object_divergence.as_dict()
    assert o["max_mm"] < 10.0 and o["n"] == 6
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


def _record_real_like_episode(db, info) -> int:
    """A real-path episode's record, as WAMGraspReal-v0 writes it, of an arm
    holding its pose for five zero steps beside a tracked box: 500 Hz ticks,
    100 Hz frames, the steps' actions."""
    rec = db.recorder()
    rec.begin(info)
    q0 = np.array([0.0, 0.8, 0.0, 2.2])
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
    track = TrackableTrack(name="box", marker_base=mb, tracked=np.ones(f, bool), position=p,
                           quaternion=np.tile([1.0, 0, 0, 0], (f, 1)), marker_actual=np.repeat((mb + p[0])[None], f, 0),
                           marker_expected=np.repeat((mb + p[0])[None], f, 0), marker_error=np.zeros((f, len(mb))))
    rec.write(TrackingFrames(t=0.05 + np.arange(f) / 100.0, frame_updated=np.ones(f, bool),
                             raw_markers=tuple(mb + p[i] for i in range(f)), trackables=(track,)))
    for s in range(5):
        a = np.zeros(6, np.float32)
        a[-2:] = -1.0                      # the hand open
        rec.write(EnvSteps.single(0.15 + 0.1 * s, a, 0.0, False, False, {"observation": np.zeros(3)}))
    rec.end(wam_gad.Outcome.ABORTED)
    return rec.experiment_id
