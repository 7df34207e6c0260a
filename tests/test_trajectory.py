"""Trajectory: roll-out, exact evaluation, sampling, time scaling, npz round trip."""
import dataclasses

import numpy as np
import pytest

import totgc_jax as tg
from totgc_jax.trajectory import Trajectory, inverse_dynamics64


@pytest.fixture(scope="module")
def traj(robot):
    """Random accelerations on 12 uneven intervals, T = 1.2345 s (not a multiple of 10 ms)."""
    rng = np.random.default_rng(0)
    dt = rng.uniform(0.5, 1.5, 12)
    dt *= 1.2345 / dt.sum()
    qdd = rng.normal(size=(12, robot.n))
    return Trajectory.from_motion(robot, rng.uniform(-1, 1, robot.n), dt, qdd, [0, 5, 12])


def test_from_motion_obeys_recursion(robot, traj):
    dt = traj.dt[:, None]
    assert traj.t[0] == 0.0 and np.isclose(traj.T, 1.2345)
    assert (traj.M, traj.N, traj.n) == (12, 2, robot.n)
    np.testing.assert_allclose(traj.qd[1:], traj.qd[:-1] + traj.qdd * dt, atol=1e-13)
    np.testing.assert_allclose(traj.q[1:], traj.q[:-1] + traj.qd[:-1] * dt + traj.qdd * dt**2 / 2, atol=1e-13)
    assert np.all(traj.qd[0] == 0.0)
    assert traj.tau.dtype == np.float64 and traj.joint_names == robot.joint_names
    np.testing.assert_allclose(traj.tau, inverse_dynamics64(robot, traj.q[:-1], traj.qd[:-1], traj.qdd))


def test_evaluate_exact_and_at_rest(robot, traj):
    # at knots: the interval on the right; at T: the end of the last interval
    at_knots = traj.evaluate(robot, traj.t)
    np.testing.assert_allclose(at_knots.q, traj.q, atol=1e-13)
    np.testing.assert_allclose(at_knots.qd, traj.qd, atol=1e-13)
    np.testing.assert_array_equal(at_knots.qdd, np.vstack([traj.qdd, traj.qdd[-1:]]))
    np.testing.assert_allclose(at_knots.tau[:-1], traj.tau, atol=1e-10)
    # inside interval 3: the quadratic
    s = 0.3 * traj.dt[3]
    mid = traj.evaluate(robot, [traj.t[3] + s])
    np.testing.assert_allclose(mid.q[0], traj.q[3] + traj.qd[3] * s + traj.qdd[3] * s**2 / 2, atol=1e-13)
    np.testing.assert_allclose(mid.qd[0], traj.qd[3] + traj.qdd[3] * s, atol=1e-13)
    # outside [0, T]: rest at the end poses, holding gravity
    rest = traj.evaluate(robot, [-1.0, traj.T + 0.5])
    np.testing.assert_array_equal(rest.q, traj.q[[0, -1]])
    assert np.all(rest.qd == 0.0) and np.all(rest.qdd == 0.0)
    np.testing.assert_allclose(rest.tau, inverse_dynamics64(robot, traj.q[[0, -1]], 0.0, 0.0))


def test_sample_grid(robot, traj):
    s = traj.sample(robot, 100.0)
    assert len(s.t) == 125  # 0, 0.01, ..., 1.23 and T = 1.2345
    assert s.t[0] == 0.0 and s.t[-1] == traj.T
    np.testing.assert_allclose(np.diff(s.t[:-1]), 0.01, atol=1e-12)
    ref = traj.evaluate(robot, s.t)
    for f in ("q", "qd", "qdd", "tau"):
        np.testing.assert_array_equal(getattr(s, f), getattr(ref, f))
    # a duration that is a multiple of the step gives no duplicated end sample
    whole = traj.time_scaled(robot, 1.0 / traj.T).sample(robot, 100.0)
    assert len(whole.t) == 101 and whole.t[-1] == 1.0


def test_time_scaled(robot, traj):
    slow = traj.time_scaled(robot, 2.0)
    expected = Trajectory.from_motion(robot, traj.q[0], traj.dt * 2.0, traj.qdd / 4.0, traj.waypoint_index)
    assert np.isclose(slow.T, 2.0 * traj.T)
    for f in ("t", "q", "qd", "qdd", "tau"):
        np.testing.assert_allclose(getattr(slow, f), getattr(expected, f), rtol=1e-12, atol=1e-12)


def test_save_load_round_trip(tmp_path, traj):
    path = tmp_path / "traj.npz"
    traj.save(path)
    loaded = Trajectory.load(path)
    assert loaded == traj and loaded.joint_names == traj.joint_names
    assert set(np.load(path).files) == {"t", "q", "qd", "qdd", "tau", "waypoint_index", "joint_names"}
    assert loaded != dataclasses.replace(traj, q=traj.q + 1e-12)


def test_shapes_are_checked(traj):
    with pytest.raises(ValueError, match="tau"):
        dataclasses.replace(traj, tau=traj.tau[:-1])
