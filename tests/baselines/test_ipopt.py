"""The CasADi + IPOPT reference: converges, certifies, is tight, and handles active RMS windows.

``robot`` (the UR5) comes from tests/conftest.py.
"""
import numpy as np
import pytest

pytest.importorskip("casadi")

from totgc_jax.baselines import ipopt
from totgc_jax.baselines.ipopt import (
    _band_starts,
    _outside_bands,
    initial_guess,
    rollout,
    segment_intervals,
    solve_ipopt,
    warm_start_intervals,
)
from totgc_jax.certify import certify
from totgc_jax.limits import Limits

# 3-waypoint ur5 paths (rad), inside the joint limits
PATHS = {
    "reach": np.array([[0.0, -1.2, 1.0, -1.4, -1.5, 0.0], [0.8, -1.6, 1.6, -1.0, -1.2, 0.6], [1.5, -1.0, 0.6, -1.8, -1.6, 1.2]]),
    "swing": np.array([[-1.0, -0.6, 0.4, 0.2, 1.0, -1.0], [0.2, -1.4, 1.2, -0.8, 0.0, 0.5], [1.2, -0.8, 1.8, 0.4, -0.8, 1.5]]),
}


@pytest.fixture(scope="module")
def limits(robot):
    return Limits.default(robot)  # acceleration 10 rad/s^2, default RMS limits


@pytest.fixture(scope="module")
def solved(robot, limits):
    """Full and peak-only solutions per path, solved once for the module."""
    out = {}
    for name, W in PATHS.items():
        full = solve_ipopt(robot, limits, W, intervals_per_segment=5)
        peak = solve_ipopt(robot, limits.peak_only(), W, intervals_per_segment=5)
        out[name] = (full, peak)
    return out


def test_interval_helpers():
    np.testing.assert_array_equal(segment_intervals(4, 3), [4, 4, 4])
    np.testing.assert_array_equal(segment_intervals([3, 5], 2), [3, 5])
    with pytest.raises(ValueError):
        segment_intervals(0, 2)
    with pytest.raises(ValueError):
        segment_intervals(2.5, 2)
    # M'_i = smallest divisor >= 2: M_i / M'_i is an integer, a prime stays as it is
    np.testing.assert_array_equal(warm_start_intervals(np.array([10, 9, 5, 4, 1, 12])), [2, 3, 5, 2, 1, 2])


def test_initial_guess_hits_waypoints_at_rest(limits):
    W = PATHS["reach"]
    Ms = np.array([4, 5])
    durations, u = initial_guess(W, Ms, limits)
    assert durations.shape == (2,) and u.shape == (9, 6)
    q, qd = rollout(W[0], np.repeat(durations / Ms, Ms), u)
    np.testing.assert_allclose(q[[0, 4, 9]], W, atol=1e-12)
    np.testing.assert_allclose(qd[[0, 4, 9]], 0.0, atol=1e-12)


@pytest.mark.parametrize("name", list(PATHS))
def test_solution_certifies_and_is_tight(robot, limits, solved, name):
    W = PATHS[name]
    full, peak = solved[name]
    for result, lim in ((full, limits), (peak, limits.peak_only())):
        assert result.success, result.ipopt_status
        assert result.trajectory.qdd.shape == (10, 6) and result.durations.shape == (2,)
        np.testing.assert_allclose(result.trajectory.T, result.T, rtol=1e-12)
        cert = certify(robot, lim, W, result.trajectory)
        assert cert.certified, str(cert)
        # time-optimal: 1% faster breaks some limit
        faster = certify(robot, lim, W, result.trajectory.time_scaled(robot, 0.99))
        assert faster.status == "violates_limits"
    # the RMS limits can only slow the motion down
    assert full.T >= peak.T * (1 - 1e-6)


def test_cold_start(robot, limits, solved):
    W = PATHS["reach"]
    cold = solve_ipopt(robot, limits, W, intervals_per_segment=5, warm_start=False)
    assert cold.success and cold.warm_start_time == 0.0 and cold.warm_start_iterations == 0
    assert certify(robot, limits, W, cold.trajectory).certified
    assert cold.T == pytest.approx(solved["reach"][0].T, rel=1e-4)


def test_active_torque_window(robot):
    """A tight 2 s torque window on the base joint binds: the certifier sees it at its limit."""
    limits = Limits.default(robot, torque_rms={"2.0": [0.03, 1, 1, 1, 1, 1]})
    W = PATHS["reach"]
    result = solve_ipopt(robot, limits, W, intervals_per_segment=4)
    assert result.success, result.ipopt_status
    cert = certify(robot, limits, W, result.trajectory)
    assert cert.certified, str(cert)
    assert cert.ratios["torque rms 2.0s"][0] == pytest.approx(1.0, abs=1e-3)


def test_window_band_check():
    b = np.linspace(0.0, 2.0, 41)  # 40 cells of 0.05 s
    starts = _band_starts(b, 0.5, 5)
    assert starts.shape == (320,) and starts.min() == 0 and starts.max() == 35  # 2 edges per node
    assert not _outside_bands(b, 0.5, starts, 5).any()
    assert not _outside_bands(b * 1.04, 0.5, starts, 5).any()  # edges moved by < 1 cell
    assert _outside_bands(b * 1.3, 0.5, starts, 5).any()  # edges left their bands
    assert not _outside_bands(b * 1.3, 0.5, np.zeros(320, int), 40).any()  # all cells: never outside
    assert _outside_bands(b * 1.3, 0.5, starts[:10], 5, np.arange(10)).shape == (10,)  # only the given edges


def test_window_bands_match_all_cells(robot):
    """Narrow window bands (re-centred while an active row has left its band) give the all-cell optimum."""
    limits = Limits.default(robot, torque_rms={"0.5": [0.05, 1, 1, 1, 1, 1]})
    W = PATHS["reach"]
    full = solve_ipopt(robot, limits, W, intervals_per_segment=4, window_band=None)
    # from the cold start the edges travel far from their first bands of 3 cells
    narrow = solve_ipopt(robot, limits, W, intervals_per_segment=4, window_band=1, warm_start=False)
    assert full.success and narrow.success, (full.ipopt_status, narrow.ipopt_status)
    assert narrow.T == pytest.approx(full.T, rel=1e-6)
    # the window binds (within the model's discretisation error, seen by the finer certifier)
    assert certify(robot, limits, W, narrow.trajectory).ratios["torque rms 0.5s"][0] > 0.99


def test_window_rows_added_when_violated(robot, monkeypatch):
    """A binding window left out of the first NLP joins it after the solve: the same optimum."""
    limits = Limits.default(robot, torque_rms={"2.0": [0.03, 1, 1, 1, 1, 1]})
    W = PATHS["reach"]
    screened = solve_ipopt(robot, limits, W, intervals_per_segment=4, warm_start=False)
    screen, calls = ipopt._NLP.screen, []

    def late(nlp, x):  # the first screening (at the start point) leaves every window out
        calls.append(x)
        if len(calls) > 1:
            screen(nlp, x)

    monkeypatch.setattr(ipopt._NLP, "screen", late)
    joined = solve_ipopt(robot, limits, W, intervals_per_segment=4, warm_start=False)
    assert screened.success and joined.success, (screened.ipopt_status, joined.ipopt_status)
    assert joined.rounds > 1
    assert joined.T == pytest.approx(screened.T, rel=1e-6)
