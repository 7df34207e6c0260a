"""Trajectory: roll-out, exact evaluation, sampling, time scaling, npz round trip."""
import dataclasses

import numpy as np
import pytest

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


@pytest.mark.parametrize("fmt", ["npz", "csv", "json"])
def test_export_round_trip(tmp_path, robot, traj, fmt):
    """Every format loads back to the very same trajectory (csv and json carry the exact knots)."""
    path = tmp_path / f"traj.{fmt}"
    traj.save(path, robot=robot, rate_hz=200.0)
    assert Trajectory.load(path) == traj
    # an explicit format wins over the suffix
    other = tmp_path / "traj.dat"
    traj.save(other, format=fmt, robot=robot)
    if fmt == "npz":
        assert Trajectory.load(other) == traj


def test_ros_joint_trajectory_layout(robot, traj):
    d = traj.joint_trajectory(robot, 100.0)
    s = traj.sample(robot, 100.0)
    assert d["joint_names"] == list(robot.joint_names) and len(d["points"]) == len(s.t) == 125
    assert d["header"] == {"stamp": {"sec": 0, "nanosec": 0}, "frame_id": ""}
    for p, t, q, qd, qdd, tau in zip(d["points"], s.t, s.q, s.qd, s.qdd, s.tau):
        assert set(p) == {"positions", "velocities", "accelerations", "effort", "time_from_start"}
        stamp = p["time_from_start"]
        assert isinstance(stamp["sec"], int) and 0 <= stamp["nanosec"] < 10**9
        assert abs(stamp["sec"] + stamp["nanosec"] * 1e-9 - t) <= 0.5e-9
        assert p["positions"] == q.tolist() and p["velocities"] == qd.tolist()
        assert p["accelerations"] == qdd.tolist() and p["effort"] == tau.tolist()
    assert d["points"][-1]["time_from_start"] == {"sec": 1, "nanosec": 234500000}
    assert "totgc_knots" not in traj.joint_trajectory(robot, 100.0, knots=False)


def test_csv_rows_are_the_samples(tmp_path, robot, traj):
    path = tmp_path / "traj.csv"
    traj.save(path, robot=robot, rate_hz=100.0)
    rows = np.loadtxt(path, delimiter=",")
    s = traj.sample(robot, 100.0)
    np.testing.assert_allclose(rows, np.column_stack([s.t, s.q, s.qd, s.qdd, s.tau]), rtol=1e-11, atol=1e-11)
    header = [line for line in path.read_text().splitlines() if line.startswith("# columns:")][0]
    assert header.split(": ")[1].split(",")[:3] == ["t", f"q_{robot.joint_names[0]}", f"q_{robot.joint_names[1]}"]


def test_export_errors(tmp_path, robot, traj):
    with pytest.raises(ValueError, match="robot"):
        traj.save(tmp_path / "x.csv")
    with pytest.raises(ValueError, match="rate"):
        traj.save(tmp_path / "x.json", robot=robot, rate_hz=0.0)
    with pytest.raises(ValueError, match="unknown trajectory format"):
        traj.save(tmp_path / "x.npz", format="xml")
    with pytest.raises(ValueError, match="rate"):
        traj.sample(robot, -1.0)
    (tmp_path / "foreign.json").write_text('{"joint_names": [], "points": []}')
    with pytest.raises(ValueError, match="totgc_knots"):
        Trajectory.load(tmp_path / "foreign.json")
    (tmp_path / "foreign.csv").write_text("0,1\n")
    with pytest.raises(ValueError, match="knots"):
        Trajectory.load(tmp_path / "foreign.csv")
    assert not (tmp_path / "x.csv").exists() and not (tmp_path / "x.json").exists()
