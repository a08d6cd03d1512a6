"""The C++ core sees the same model as the Python side (issue 2, item 6)."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

import wamctl
from wam_description import load
from wam_description.urdf import to_urdf


def cxx_vs_python_max_err(arm: str = "wam4", n_configs: int = 1000, seed: int = 0) -> float:
    """Max |C++ − Python Pinocchio| over gravity (N·m), tool position (m),
    rotation and the 6×n Jacobian, on random configurations within limits."""
    robot = load(arm)
    xml = to_urdf(robot)
    cm = wamctl.ArmModel.from_urdf_xml(xml)
    cd = wamctl.ArmData(cm)
    pm = pin.buildModelFromXML(xml)
    pd = pm.createData()
    tool = pm.getFrameId("tool")
    rng = np.random.default_rng(seed)
    err = 0.0
    for q in rng.uniform(robot.lower, robot.upper, size=(n_configs, robot.dof)):
        g_py = pin.computeGeneralizedGravity(pm, pd, q)
        pin.computeJointJacobians(pm, pd, q)
        pin.updateFramePlacements(pm, pd)
        J_py = pin.getFrameJacobian(pm, pd, tool, pin.LOCAL_WORLD_ALIGNED)
        p, R, J = wamctl.tool_kinematics(cm, cd, q)
        g = wamctl.gravity(cm, cd, q)
        err = max(err, np.abs(g - g_py).max(), np.abs(p - pd.oMf[tool].translation).max(),
                  np.abs(R - pd.oMf[tool].rotation).max(), np.abs(J - J_py).max())
    return float(err)


@pytest.mark.parametrize("arm", ["wam4", "wam7"])
def test_cxx_gravity_jacobian_and_fk_equal_the_python_side(arm):
    assert cxx_vs_python_max_err(arm, 1000) < 1e-9


def test_cxx_model_reads_the_descriptions_limits():
    robot = load("wam4")
    m = wamctl.ArmModel.from_urdf_xml(to_urdf(robot))
    assert m.dof == 4
    assert np.allclose(m.q_min, robot.lower) and np.allclose(m.q_max, robot.upper)
    assert np.allclose(m.tau_max, robot.effort_limit)


def test_a_malformed_urdf_is_refused_with_a_clear_error():
    with pytest.raises(ValueError, match="URDF"):
        wamctl.ArmModel.from_urdf_xml("<robot name='x'><link name='a'/></robot>")
