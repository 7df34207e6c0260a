"""TOPP-RA baseline: peak-limited, follows the spline through the waypoints; reduced peaks meet the RMS limits."""
import numpy as np
import pytest

pytest.importorskip("toppra")

import totgc_jax as tg  # noqa: E402
from totgc_jax.baselines.toppra import (INTERVALS, ToppraError, plan_toppra, reduced_peak_toppra,  # noqa: E402
                                        rms_ratio)

W = np.array([[1.57, -1.2, 1.6, -1.97, -1.57, 0.0],  # three waypoints of the demo's package-sorting path
              [0.4, -1.45, 1.25, -1.37, -1.57, 0.8],
              [-0.6, -1.1, 1.7, -2.17, -1.57, 1.2]])


@pytest.fixture(scope="module")
def limits(robot):
    return tg.Limits.default(robot, acceleration=30.0, velocity_rms={"whole": 0.75, "2.0": 0.9},
                             torque_rms={"whole": 0.22, "2.0": 0.45})


@pytest.fixture(scope="module")
def full(robot, limits):
    return plan_toppra(robot, limits, W)


def test_toppra_meets_peaks_and_follows_the_waypoints(robot, limits, full):
    traj = full.trajectory
    assert traj.M == INTERVALS and full.scale == 1.0 and full.T == traj.T > 0
    assert np.abs(traj.qd[[0, -1]]).max() < 1e-12  # rest to rest
    # every waypoint at a knot, to the conversion's accuracy (not the certifier's 1e-6)
    assert np.abs(traj.q[traj.waypoint_index] - W).max() < 1e-3
    r = full.certificate.ratios
    for kind in ("velocity", "acceleration", "torque"):
        assert r[kind].max() <= 1.01, kind  # TOPP-RA bounds them at its gridpoints
    assert max(r["velocity"].max(), r["acceleration"].max(), r["torque"].max()) > 0.99  # time-optimal: one binds
    assert not full.rms_ok and rms_ratio(full.certificate) > 1.05  # peak-only: violates a continuous limit


def test_reduced_peaks_meet_the_rms_limits(robot, limits, full):
    red = reduced_peak_toppra(robot, limits, W, resolution=0.01)
    assert red.rms_ok and rms_ratio(red.certificate) <= 1.001
    assert 0.2 < red.scale < 1.0 and red.T > full.T and red.solves >= 3
    # a bit more peak (one resolution step) would violate them again
    faster = plan_toppra(robot, limits, W, scale=min(1.0, red.scale + 0.01))
    assert not faster.rms_ok


def test_toppra_errors(robot, limits):
    with pytest.raises(ToppraError, match="distinct"):
        plan_toppra(robot, limits, np.stack([W[0], W[0]]))
    weak = tg.Limits.default(robot, torque_rms={"whole": 0.05})  # below gravity whatever the speed
    with pytest.raises(ToppraError):
        reduced_peak_toppra(robot, weak, W)
