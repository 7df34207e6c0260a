"""``load_robot``: built-in robots, clear errors, and joint locking.

A robot with locked joints must have the dynamics of the full URDF model with
those joints held still at their locked values, both as Pinocchio's reduced
model (``pinocchio_model``) and as the full model restricted to the kept joints.
"""
from __future__ import annotations

import jax
import numpy as np
import pinocchio as pin
import pytest

import totgc_jax as tg
from totgc_jax.robot import dynamics as dyn
from totgc_jax.robot.library import BUILTIN, builtin_urdf, pinocchio_model

PANDA_ARM = [f"panda_joint{i}" for i in range(1, 8)]


@pytest.mark.parametrize("name, n", [("ur5", 6), ("ur10", 6), ("panda", 7), ("xarm7", 7)])
def test_builtin_robots(name, n):
    robot = tg.load_robot(name)
    assert name in BUILTIN and robot.name == name and robot.n == n
    assert robot.urdf_path == str(builtin_urdf(name))
    assert robot.joint_types == ("revolute",) * n and robot.parents == tuple(range(-1, n - 1))
    assert np.all(robot.position_lower < robot.position_upper)
    assert np.all(robot.velocity_limit > 0) and np.all(robot.effort_limit > 0) and np.all(robot.mass > 0)


def test_unknown_robot_name():
    with pytest.raises(ValueError, match="unknown robot 'ur3'.*ur5, ur10, panda, xarm7"):
        tg.load_robot("ur3")


def test_missing_urdf_file(tmp_path):
    with pytest.raises(ValueError, match="URDF file not found"):
        tg.load_robot(str(tmp_path / "missing.urdf"))


def test_unparsable_urdf(tmp_path):
    path = tmp_path / "broken.urdf"
    path.write_text("<robot name='broken'><link name='a'>")
    with pytest.raises(ValueError, match="cannot parse URDF"):
        tg.load_robot(str(path))


def test_unknown_joint_names():
    with pytest.raises(ValueError, match=r"unknown joint\(s\) \['elbow'\]"):
        tg.load_robot("ur5", joints=["shoulder_pan_joint", "elbow"])
    with pytest.raises(ValueError, match=r"unknown joint\(s\) \['wrist_9_joint'\]"):
        tg.load_robot("ur5", joints=["elbow_joint"], locked={"wrist_9_joint": 0.0})


def test_locked_value_outside_limits():
    with pytest.raises(ValueError, match="locked value 4.0 of joint 'elbow_joint' is outside its limits"):
        tg.load_robot("ur5", joints=["shoulder_pan_joint"], locked={"elbow_joint": 4.0})


@jax.jit
def tau_and_mass_matrix(robot, q, qd, qdd):
    """Inverse dynamics and mass matrix in one compiled call."""
    return dyn.inverse_dynamics(robot, q, qd, qdd), dyn.mass_matrix(robot, q)


def check_locked_dynamics(robot, n_samples=50, seed=0):
    """tau and M of ``robot`` against Pinocchio's reduced model and the full URDF model
    with the locked joints at their values and at rest (float64, max |error| <= 1e-10)."""
    rng = np.random.default_rng(seed)
    q, qd, qdd = (rng.uniform(-2.0, 2.0, (n_samples, robot.n)) for _ in range(3))
    reduced, full = pinocchio_model(robot), pin.buildModelFromUrdf(robot.urdf_path)
    kept = [full.idx_qs[full.getJointId(j)] for j in robot.joint_names]
    assert list(reduced.names)[1:] == list(robot.joint_names)
    q_full = pin.neutral(full)
    for jname, value in robot.locked:
        q_full[full.idx_qs[full.getJointId(jname)]] = value
    d_red, d_full = reduced.createData(), full.createData()
    ref_red, ref_full = [], []
    for x, v, a in zip(q, qd, qdd):
        xf, vf, af = q_full.copy(), np.zeros(full.nv), np.zeros(full.nv)
        xf[kept], vf[kept], af[kept] = x, v, a
        ref_red.append((np.array(pin.rnea(reduced, d_red, x, v, a)), np.array(pin.crba(reduced, d_red, x))))
        ref_full.append((np.array(pin.rnea(full, d_full, xf, vf, af))[kept],
                         np.array(pin.crba(full, d_full, xf))[np.ix_(kept, kept)]))
    with jax.enable_x64(True):
        tau, M = (np.asarray(x) for x in tau_and_mass_matrix(robot, q, qd, qdd))
    for ref in (ref_red, ref_full):
        tau_ref, M_ref = (np.array(r) for r in zip(*ref))
        M_ref = np.triu(M_ref) + np.swapaxes(np.triu(M_ref, 1), -1, -2)  # crba fills the upper triangle
        assert np.abs(tau - tau_ref).max() <= 1e-10
        assert np.abs(M - M_ref).max() <= 1e-10


def test_panda_locks_its_fingers():
    robot = tg.load_robot("panda")
    assert robot.joint_names == tuple(PANDA_ARM)
    assert robot.locked == (("panda_finger_joint1", 0.0), ("panda_finger_joint2", 0.0))
    full = pin.buildModelFromUrdf(robot.urdf_path)
    moving_mass = sum(I.mass for I in list(full.inertias)[1:])  # [0]: the fixed base, part of the universe
    assert robot.mass.sum() == pytest.approx(moving_mass, rel=1e-12)  # fingers merged, not dropped
    check_locked_dynamics(robot)


def test_joint_subset_of_ur5():
    keep = ["shoulder_lift_joint", "elbow_joint", "wrist_1_joint"]
    robot = tg.load_robot("ur5", joints=keep, locked={"shoulder_pan_joint": 0.4, "wrist_2_joint": -1.0})
    assert robot.n == 3 and robot.joint_names == tuple(keep)
    assert robot.locked == (("shoulder_pan_joint", 0.4), ("wrist_2_joint", -1.0), ("wrist_3_joint", 0.0))
    np.testing.assert_allclose(robot.position_upper, [2 * np.pi, np.pi, 2 * np.pi])
    check_locked_dynamics(robot)
