"""certify(): status per failure kind, exact peak and RMS figures against closed forms and brute force."""
import dataclasses

import numpy as np
import pytest

from totgc_jax.certify import TOLERANCE, certify, window_rms_curve
from totgc_jax.limits import Limits
from totgc_jax.trajectory import Trajectory

W = np.array([
    [0.0, -1.2, 1.0, -1.0, -1.5, 0.0],
    [0.8, -1.6, 1.5, -0.6, -1.2, 0.4],
    [0.2, -0.9, 0.6, -1.4, -1.6, -0.3],
    [-0.4, -1.3, 1.2, -1.0, -1.4, 0.2],
])
DURATIONS = np.array([1.0, 1.5, 1.205])


def bang_bang(robot, W, durations, per_segment=6):
    """Rest-to-rest per segment: +a for the first half of its intervals, -a for the second."""
    a = 4.0 * np.diff(W, axis=0) / durations[:, None] ** 2  # (N, n)
    qdd = np.repeat(np.stack([a, -a], axis=1), per_segment // 2, axis=1).reshape(-1, W.shape[1])
    dt = np.repeat(durations / per_segment, per_segment)
    return Trajectory.from_motion(robot, W[0], dt, qdd, np.arange(len(W)) * per_segment)


def loose_limits(robot, traj, acceleration_margin=1.1, window="1.0"):
    """Limits 2x the motion's dense-sampled peaks (acceleration: ``acceleration_margin`` x)."""
    dense = traj.sample(robot, 2000.0)
    v, tau = np.abs(dense.qd).max(0) + 0.1, np.abs(dense.tau).max(0) + 1.0
    return Limits(
        position_lower=dense.q.min(0) - 0.5,
        position_upper=dense.q.max(0) + 0.5,
        velocity_peak=2 * v,
        acceleration_peak=acceleration_margin * np.maximum(np.abs(traj.qdd).max(0), 1e-3),
        torque_peak=2 * tau,
        velocity_rms={"whole": 2 * v, window: 2 * v},
        torque_rms={"whole": 2 * tau, window: 2 * tau},
    )


@pytest.fixture(scope="module")
def traj(robot):
    return bang_bang(robot, W, DURATIONS)


@pytest.fixture(scope="module")
def limits(robot, traj):
    return loose_limits(robot, traj)


def test_bang_bang_certifies(robot, limits, traj):
    cert = certify(robot, limits, W, traj)
    assert cert.certified and cert.status == "certified", str(cert)
    assert cert.waypoint_error < 1e-12 and cert.knot_error < 1e-13
    assert set(cert.ratios) == {
        "position", "velocity", "acceleration", "torque",
        "velocity rms whole", "velocity rms 1.0s", "torque rms whole", "torque rms 1.0s",
    }
    assert all(r.shape == (robot.n,) for r in cert.ratios.values())
    assert cert.worst == f"acceleration, joint {robot.joint_names[int(np.argmax(cert.ratios['acceleration']))]}"
    assert np.isclose(cert.worst_ratio, 1 / 1.1)
    assert "certified" in str(cert) and robot.joint_names[0] in str(cert)


def test_faster_violates_limits(robot, limits, traj):
    cert = certify(robot, limits, W, traj.time_scaled(robot, 0.8))
    assert not cert.certified and cert.status == "violates_limits"
    assert cert.worst.startswith(("acceleration", "torque")) and cert.worst_ratio > TOLERANCE
    assert np.isclose(cert.ratios["acceleration"].max(), 1 / 1.1 / 0.8**2)


def test_missed_waypoint(robot, limits, traj):
    W_off = W.copy()
    W_off[2, 3] += 1e-4
    cert = certify(robot, limits, W_off, traj)
    assert cert.status == "misses_waypoints" and not cert.certified
    assert np.isclose(cert.waypoint_error, 1e-4, rtol=1e-6)
    wrong_index = dataclasses.replace(traj, waypoint_index=traj.waypoint_index[:-1])
    assert certify(robot, limits, W, wrong_index).status == "misses_waypoints"


def test_corrupted_knot(robot, limits, traj):
    q = traj.q.copy()
    q[3, 1] += 1e-6  # not a waypoint knot
    cert = certify(robot, limits, W, dataclasses.replace(traj, q=q))
    assert cert.status == "inconsistent_knots" and not cert.certified
    assert cert.knot_error > 1e-9


def test_position_vertex_between_samples(robot):
    """Velocity crosses zero at 17/32 of an interval, between samples 8 and 9 of 16."""
    qdd = np.zeros((3, robot.n))
    qdd[:, 0] = [1.0, -32.0 / 17.0, 0.0]
    traj = Trajectory.from_motion(robot, np.zeros(robot.n), np.ones(3), qdd, [0, 3])
    top = 0.5 + 0.5 * 17.0 / 32.0  # q at the vertex
    big = np.full(robot.n, 1e3)
    limits = Limits(-np.full(robot.n, top), np.full(robot.n, top), big, big, big, {}, {})
    cert = certify(robot, limits, traj.q[[0, -1]], traj)
    assert abs(cert.ratios["position"][0] - 1.0) < 1e-12


def test_whole_velocity_rms_closed_form(robot):
    """One joint, qd triangular with peak v: RMS over [0, T] is v / sqrt(3)."""
    W1 = np.zeros((2, robot.n))
    W1[1, 0] = 1.3
    T = 2.0
    traj = bang_bang(robot, W1, np.array([T]), per_segment=2)
    v = 2 * 1.3 / T
    limits = loose_limits(robot, traj)
    cert = certify(robot, limits, W1, traj)
    assert abs(cert.ratios["velocity rms whole"][0] * limits.velocity_rms["whole"][0] - v / np.sqrt(3)) < 1e-9


def brute_force_window_rms(robot, traj, W, kind, w, points=20000):
    """Max over window starts s in [-w, T] of the RMS over [s, s + w], by a dense trapezoid rule."""
    h = (traj.T + 2 * w) / points
    t = -w + h * np.arange(points + 1)
    s = traj.evaluate(robot, t)
    x2 = (s.qd if kind == "velocity" else s.tau) ** 2
    F = np.concatenate([np.zeros((1, traj.n)), np.cumsum(h * (x2[1:] + x2[:-1]) / 2, axis=0)])
    lag = int(round(w / h))
    return np.sqrt((F[lag:] - F[:-lag]).max(0) / (lag * h))


@pytest.mark.parametrize("kind", ["velocity", "torque"])
def test_window_rms_matches_brute_force(robot, traj, kind):
    w = 1.0
    curve_t, curve = window_rms_curve(traj, robot, kind, w, W)
    assert curve_t[0] == 0.0 and np.isclose(curve_t[-1], traj.T + w) and np.all(np.diff(curve_t) > 0)
    exact = brute_force_window_rms(robot, traj, W, kind, w)
    np.testing.assert_allclose(curve.max(0), exact, rtol=1e-3)
    # the windows straddling 0 and T: the rest state fills the part outside [0, T]
    if kind == "torque":
        gravity = np.abs(traj.evaluate(robot, [-1.0, traj.T + 1.0]).tau)
        np.testing.assert_allclose(curve[[0, -1]], gravity, rtol=1e-9, atol=1e-12)


def test_window_rms_ratio_is_curve_max(robot, limits, traj):
    cert = certify(robot, limits, W, traj)
    _, curve = window_rms_curve(traj, robot, "torque", 1.0, W)
    np.testing.assert_allclose(cert.ratios["torque rms 1.0s"], curve.max(0) / limits.torque_rms["1.0"], rtol=1e-14)


def test_bad_input(robot, limits, traj):
    with pytest.raises(ValueError, match="substeps"):
        certify(robot, limits, W, traj, substeps=15)
    with pytest.raises(ValueError, match="do not match"):
        certify(robot, limits, W[:, :3], traj)


def test_certify_many_equals_certify_one_by_one(robot, limits, traj):
    """Trajectories on the same intervals (certified together) and one with a payload (alone) get the
    certificates that certify gives each: statuses, worst constraints and every ratio."""
    import totgc_jax as tg
    from totgc_jax.certify import certify_many

    faster = traj.time_scaled(robot, 0.8)
    other = bang_bang(robot, W[::-1], DURATIONS[::-1])
    carrying = dataclasses.replace(traj, payload=(None, tg.Payload(3.0, com=(0.0, 0.0, 0.05)), None))
    paths = [traj, faster, other, carrying]
    Ws = np.stack([W, W, W[::-1], W])
    many = certify_many(robot, limits, Ws, paths)
    for cert, Wp, tr in zip(many, Ws, paths):
        ref = certify(robot, limits, Wp, tr)
        assert (cert.status, cert.worst, cert.worst_ratio) == (ref.status, ref.worst, ref.worst_ratio)
        assert cert.ratios.keys() == ref.ratios.keys()
        for key in ref.ratios:
            np.testing.assert_array_equal(cert.ratios[key], ref.ratios[key])
    assert [c.status for c in many][:2] == ["certified", "violates_limits"]
    assert many[3].ratios["torque"].max() != many[0].ratios["torque"].max()
