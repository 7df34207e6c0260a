"""report.py: energy and actuator life against brute force, the paper-style tables."""
import numpy as np
import pytest

import totgc_jax as tg
from totgc_jax.report import (DEFAULT_RATING, RPM_PER_RAD_S, ActuatorRating, actuator_life, energy, evaluate,
                              most_loaded_joint, tables)
from totgc_jax.trajectory import Trajectory

W = np.array([[0.0, -1.2, 1.0, -1.0, -1.5, 0.0],
              [0.8, -1.6, 1.5, -0.6, -1.5, 0.4],
              [0.2, -0.9, 0.6, -1.4, -1.5, -0.3]])  # wrist_2 (joint 4) never moves


def bang_bang(robot, durations, per_segment=6):
    a = 4.0 * np.diff(W, axis=0) / np.asarray(durations)[:, None] ** 2
    qdd = np.repeat(np.stack([a, -a], axis=1), per_segment // 2, axis=1).reshape(-1, W.shape[1])
    dt = np.repeat(np.asarray(durations) / per_segment, per_segment)
    return Trajectory.from_motion(robot, W[0], dt, qdd, np.arange(len(W)) * per_segment)


@pytest.fixture(scope="module")
def slow(robot):
    return bang_bang(robot, [2.0, 2.5])


@pytest.fixture(scope="module")
def fast(robot):
    return bang_bang(robot, [1.0, 1.25])


@pytest.fixture(scope="module")
def dense(robot, slow):
    t = np.linspace(0.0, slow.T, 40001)
    return t, slow.evaluate(robot, t)


def test_energy_matches_brute_force(robot, slow, dense):
    t, s = dense
    e_joint, e_robot = energy(robot, slow)
    p = s.tau * s.qd
    np.testing.assert_allclose(e_joint, np.trapezoid(np.abs(p), t, axis=0), rtol=1e-4, atol=1e-9)
    assert e_robot == pytest.approx(np.trapezoid(np.abs(p.sum(axis=1)), t), rel=1e-4)
    assert e_robot <= e_joint.sum() + 1e-9  # |sum| <= sum |.|


def test_actuator_life_is_paper_eq_19(robot, slow, dense):
    limits = tg.Limits.default(robot)
    t, s = dense
    V = np.abs(s.qd) * RPM_PER_RAD_S
    moved = np.trapezoid(V, t, axis=0)
    with np.errstate(divide="ignore", invalid="ignore"):
        v_avg = DEFAULT_RATING.gear_ratio * moved / slow.T
        tau_avg = np.cbrt(np.trapezoid(V * np.abs(s.tau) ** 3, t, axis=0) / moved)
        expected = DEFAULT_RATING.rated_life_h * DEFAULT_RATING.rated_input_speed_rpm / v_avg * (
            0.4 * limits.torque_peak / tau_avg) ** 3
    life = actuator_life(robot, limits, slow)
    moving = np.isfinite(expected)
    np.testing.assert_allclose(life[moving], expected[moving], rtol=1e-3)
    assert np.isinf(life[4]) and not moving[4]  # a joint that never moves does not wear
    # L_h ~ L_n * tau_r^3 / V_avg
    rated = ActuatorRating(rated_life_h=25_000.0, rated_torque=tuple(0.8 * limits.torque_peak))
    np.testing.assert_allclose(actuator_life(robot, limits, slow, rated)[moving], life[moving] * 0.5 * 8, rtol=1e-12)
    assert np.all(actuator_life(robot, limits, bang_bang(robot, [1.0, 1.25]))[moving] < life[moving])


def test_tables_mark_violations(robot, slow, fast, capsys):
    # gravity dominates torque here: the fast motion violates the velocity RMS, torque RMS stays within
    limits = tg.Limits.default(robot, velocity_rms={"whole": 0.15, "2.0": 0.85}, torque_rms={"whole": 0.22, "2.0": 0.3})
    rows = [evaluate(robot, limits, "slow", slow, W), evaluate(robot, limits, "fast", fast, W)]
    assert rows[0].meets_all_limits and not rows[1].meets_all_limits
    j = most_loaded_joint(rows)
    torque_rms = np.max([rows[1].certificate.ratios[k] for k in rows[1].certificate.ratios if k.startswith("torque rms")],
                        axis=0)
    assert j == int(np.argmax(torque_rms))
    text = tables(rows, limits, robot)
    assert "Table I" in text and "Table II" in text and robot.joint_names[j] in text
    line = [row for row in text.splitlines() if row.startswith("velocity RMS whole")][0]
    assert line.split()[-1] == "!" and line.split()[-3] != "!"  # "... <slow> <fast> !"
    line = [row for row in text.splitlines() if row.startswith("torque RMS whole")][0]
    assert "!" not in line
    # the figures in the table are the certificate's: RMS value = ratio x limit
    assert rows[1].rms["torque rms whole"][j] == pytest.approx(
        rows[1].certificate.ratios["torque rms whole"][j] * limits.torque_rms["whole"][j])
    assert rows[0].T == pytest.approx(4.5) and rows[1].T == pytest.approx(2.25)
    for label in ("average power", "energy, robot [J]", "actuator life"):
        assert label in text
