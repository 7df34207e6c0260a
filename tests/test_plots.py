"""plots.py: the figures have labelled axes with units and readable legends, and are written as PNG."""
import numpy as np
import pytest

import totgc_jax as tg
from totgc_jax.planner import PathResult, PlanResult
from totgc_jax.plots import batch_figure, comparison_figure, trajectory_figure, worst_joint
from totgc_jax.report import evaluate
from totgc_jax.trajectory import Trajectory

PNG = b"\x89PNG\r\n\x1a\n"
W = np.array([[0.0, -1.2, 1.0, -1.0, -1.5, 0.0],
              [0.8, -1.6, 1.5, -0.6, -1.2, 0.4],
              [0.2, -0.9, 0.6, -1.4, -1.6, -0.3]])


def bang_bang(robot, durations, per_segment=6):
    a = 4.0 * np.diff(W, axis=0) / np.asarray(durations)[:, None] ** 2
    qdd = np.repeat(np.stack([a, -a], axis=1), per_segment // 2, axis=1).reshape(-1, W.shape[1])
    dt = np.repeat(np.asarray(durations) / per_segment, per_segment)
    return Trajectory.from_motion(robot, W[0], dt, qdd, np.arange(len(W)) * per_segment)


@pytest.fixture(scope="module")
def limits(robot):
    return tg.Limits.default(robot, velocity_rms={"whole": 0.2, "2.0": 0.5})


@pytest.fixture(scope="module")
def trajectories(robot):
    return bang_bang(robot, [2.0, 2.5]), bang_bang(robot, [1.0, 1.25])


def _check_axes(fig, n_axes):
    axes = fig.get_axes()
    assert len(axes) == n_axes
    for ax in axes:
        label = ax.get_ylabel()
        assert "[" in label and "]" in label, label  # a unit
        assert ax.get_legend() is not None and ax.get_legend().get_texts()
    assert axes[-1].get_xlabel().startswith("time [s]")


def test_comparison_figure(tmp_path, robot, limits, trajectories):
    rows = [evaluate(robot, limits, name, traj, W) for name, traj in zip(("slow", "fast"), trajectories)]
    path = tmp_path / "cmp.png"
    fig = comparison_figure(robot, limits, rows, joint=1, path=path)
    assert path.read_bytes()[:8] == PNG
    _check_axes(fig, 5)  # position, velocity, velocity RMS, torque, torque RMS
    top = [t.get_text() for t in fig.get_axes()[0].get_legend().get_texts()]
    assert top == ["slow (T = 4.50 s)", "fast (T = 2.25 s)"]
    limits_text = " ".join(t.get_text() for ax in fig.get_axes() for t in ax.get_legend().get_texts())
    for needle in ("peak limit +-3.15 rad/s", "2 s window RMS limit", "whole-trajectory RMS limit", "N m"):
        assert needle in limits_text
    # time axis to the end of the last window after the slower motion
    assert fig.get_axes()[0].get_xlim() == pytest.approx((0.0, 4.5 + 2.0))


def test_trajectory_figure_highlights_worst_joint(tmp_path, robot, limits, trajectories):
    fast = trajectories[1]
    cert = tg.certify(robot, limits, W, fast)
    j = worst_joint(cert)
    assert robot.joint_names[j] in cert.worst
    path = tmp_path / "one.svg"
    fig = trajectory_figure(robot, limits, W, fast, path=path)
    assert path.read_text().lstrip().startswith("<?xml")
    _check_axes(fig, 5)
    legend = [t.get_text() for t in fig.get_axes()[0].get_legend().get_texts()]
    assert legend[0].startswith(f"{robot.joint_names[j]} (worst joint") and legend[1] == "other joints"
    assert "violates_limits" in fig._suptitle.get_text()


def test_batch_figure(tmp_path, robot, limits, trajectories):
    paths = []
    for i, traj in enumerate(trajectories * 3):
        cert = tg.certify(robot, limits, W, traj)
        paths.append(PathResult(traj.T, "certified" if i % 2 == 0 else cert.status, traj, cert))
    paths.append(PathResult(np.nan, "infeasible", None, None, reason="outside"))
    path = tmp_path / "batch.png"
    fig = batch_figure(PlanResult(tuple(paths)), path=path)
    assert path.read_bytes()[:8] == PNG
    ax_t, ax_r = fig.get_axes()
    assert ax_t.get_xlabel() == "trajectory time T [s] (certified paths)"
    assert ax_r.get_xlabel().startswith("worst constraint ratio")
    assert ax_t.get_ylabel() == ax_r.get_ylabel() == "paths"
    assert sum(p.get_height() for p in ax_t.patches) == 3  # certified paths only
    assert sum(p.get_height() for p in ax_r.patches) == 6  # every path with a certificate
    assert fig._suptitle.get_text() == "7 paths, 3 certified"


def test_batch_figure_of_paths_with_equal_times(tmp_path, robot, limits, trajectories):
    """A path and its way back have the same T to round-off: both histograms still draw them."""
    traj = trajectories[0]
    cert = tg.certify(robot, limits, W, traj)
    paths = (PathResult(traj.T, "certified", traj, cert),
             PathResult(np.nextafter(traj.T, 2 * traj.T), "certified", traj, cert))
    fig = batch_figure(PlanResult(paths), path=tmp_path / "batch.png")
    ax_t, ax_r = fig.get_axes()
    assert sum(p.get_height() for p in ax_t.patches) == 2
    assert sum(p.get_height() for p in ax_r.patches) == 2
