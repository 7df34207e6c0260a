"""Independent float64 check of an executed trajectory (docs/certification.md).

Nothing here reuses the planner's discretisation: the motion is re-evaluated from
its knots at ``substeps + 1`` points per interval (both ends, torque with that
interval's own acceleration), and the integral of x^2 (x = velocity or torque)
uses Simpson's rule on consecutive sample pairs.
"""
from __future__ import annotations

import dataclasses
from typing import Optional

import numpy as np

from .limits import WHOLE, Limits
from .robot import Robot
from .robot import payload as _payload
from .robot.dynamics import point_velocity64
from .trajectory import Samples, Trajectory

#: a certified trajectory stays within this multiple of every limit
TOLERANCE = 1.001
#: waypoints (rad) and start/end velocities (rad/s) must be hit within this
WAYPOINT_TOLERANCE = 1e-6
#: knots must obey the double-integrator recursion within this, relative to the motion
KNOT_TOLERANCE = 1e-9

_RMS_KINDS = ("velocity", "torque")


def _interval_samples(robot: Robot, trajectories, substeps: int) -> list:
    """The motion at substeps+1 equally spaced points of every interval of each trajectory (all on the
    same intervals and payloads): Samples of arrays (M, substeps+1, n), the torques of all of them
    from one inverse-dynamics call."""
    if substeps < 16 or substeps % 2:
        raise ValueError(f"substeps must be even and >= 16, got {substeps}")
    frac = np.arange(substeps + 1) / substeps
    k = np.arange(trajectories[0].M)[:, None]
    states = []
    for trajectory in trajectories:
        s = trajectory.dt[:, None, None] * frac[None, :, None]  # (M, S+1, 1) local time
        states.append((trajectory.t[:-1, None] + s[..., 0], *trajectory.local(k, s)))
    t, q, qd, qdd = (np.stack(x) for x in zip(*states))
    tau = trajectories[0].torques(robot, np.broadcast_to(k, t.shape), q, qd, qdd)
    return [Samples(t[b], q[b], qd[b], qdd[b], tau[b]) for b in range(len(trajectories))]


def _rest_torques(robot: Robot, trajectories, W: np.ndarray) -> np.ndarray:
    """Gravity torque (B, 2, n) at the start and end pose of paths W (B, N+1, n), holding the first and
    the last segment's payload (all trajectories on the same intervals and payloads)."""
    B, n, M = len(trajectories), trajectories[0].n, trajectories[0].M
    zero = np.zeros((B, 2, n))
    return trajectories[0].torques(robot, np.broadcast_to(np.array([0, M - 1]), (B, 2)), W[:, [0, -1]], zero, zero)


@dataclasses.dataclass(frozen=True)
class _Cumulative:
    """F(t) = integral_0^t x^2 per joint, linear between panel boundaries, rest outside [0, T].

    t: panel boundaries (K+1,) s from 0 to T; F: (K+1, n) at them; rest_start / rest_end:
    x^2 (n,) of the rest state before 0 and after T (so F(t) = t * rest_start for t < 0).
    """

    t: np.ndarray
    F: np.ndarray
    rest_start: np.ndarray
    rest_end: np.ndarray

    @classmethod
    def simpson(cls, t: np.ndarray, x: np.ndarray, rest_start: np.ndarray, rest_end: np.ndarray) -> "_Cumulative":
        """From knot times t (M+1,) and samples x (M, S+1, n) of each interval (S even); rest values x (n,)."""
        substeps = x.shape[1] - 1
        h = (np.diff(t) / substeps)[:, None, None]
        f = x**2
        panels = h / 3.0 * (f[:, :-1:2] + 4.0 * f[:, 1::2] + f[:, 2::2])  # (M, S/2, n)
        starts = t[:-1, None] + 2.0 * h[..., 0] * np.arange(substeps // 2)  # (M, S/2)
        F = np.concatenate([np.zeros((1, x.shape[2])), np.cumsum(panels.reshape(-1, x.shape[2]), axis=0)])
        return cls(np.append(starts.ravel(), t[-1]), F, rest_start**2, rest_end**2)

    @property
    def T(self) -> float:
        """Duration in s."""
        return float(self.t[-1])

    def __call__(self, s: np.ndarray) -> np.ndarray:
        """F at times s (k,) s -> (k, n), O(k log K)."""
        sc = np.clip(s, 0.0, self.T)
        i = np.clip(np.searchsorted(self.t, sc, side="right") - 1, 0, len(self.t) - 2)
        frac = ((sc - self.t[i]) / (self.t[i + 1] - self.t[i]))[:, None]
        F = self.F[i] + frac * (self.F[i + 1] - self.F[i])
        return F + np.minimum(s, 0.0)[:, None] * self.rest_start + np.maximum(s - self.T, 0.0)[:, None] * self.rest_end

    def whole_rms(self) -> np.ndarray:
        """RMS over [0, T], (n,)."""
        return np.sqrt(self.F[-1] / self.T)

    def window_rms(self, w: float) -> tuple[np.ndarray, np.ndarray]:
        """RMS over [e - w, e] for every window end e at a breakpoint: ends (k,), rms (k, n).

        Breakpoints are the ends of [p, p + w] and [p - w, p] for every panel boundary p;
        F being piecewise linear, the worst window over every real start is among them.
        """
        ends = np.unique(np.concatenate([self.t, self.t + w]))
        mean_square = (self(ends) - self(ends - w)) / w
        return ends, np.sqrt(np.maximum(mean_square, 0.0))


def _cumulative(trajectory: Trajectory, samples: Samples, kind: str, rest_torque: np.ndarray) -> _Cumulative:
    """Cumulative integral of velocity^2 or torque^2 (``kind``); at rest before 0 and after T, where the
    torque is ``rest_torque`` (2, n) (`_rest_torques`)."""
    if kind == "velocity":
        x, rest = samples.qd, np.zeros((2, trajectory.n))
    elif kind == "torque":
        x, rest = samples.tau, rest_torque
    else:
        raise ValueError(f"kind must be 'velocity' or 'torque', got {kind!r}")
    return _Cumulative.simpson(trajectory.t, x, rest[0], rest[1])


def window_rms_curve(
    trajectory: Trajectory, robot: Robot, kind: str, w: float, W, substeps: int = 16
) -> tuple[np.ndarray, np.ndarray]:
    """Sliding-window RMS of velocity (rad/s) or torque (N m) vs window end time, for plots.

    kind: "velocity" or "torque"; w: window length in s; W (N+1, n): the waypoints
    (the robot rests at W[0] before 0 and at W[-1] after T). Returns window ends (k,)
    in s, from 0 to T + w, and the RMS (k, n) over [end - w, end]; exact breakpoints
    of the certifier's piecewise-linear cumulative integral.
    """
    W = np.asarray(W, dtype=np.float64)
    samples = _interval_samples(robot, [trajectory], substeps)[0]
    rest = _rest_torques(robot, [trajectory], W[None])[0] if kind == "torque" else None
    return _cumulative(trajectory, samples, kind, rest).window_rms(float(w))


@dataclasses.dataclass(frozen=True)
class Certificate:
    """Outcome of `certify`.

    status: "certified", "inconsistent_knots", "misses_waypoints" or "violates_limits"
    (the first that applies, in this order). ratios: per-joint worst value / limit (n,)
    per constraint ("position", "velocity", "acceleration", "torque", "velocity rms whole",
    "torque rms 2.0s", ...). tool_speed: with a tool-speed limit, the worst speed of its point over
    its (segment's) peak, else None. worst / worst_ratio: the constraint and joint (or "tool speed")
    with the largest ratio (reported whatever the status). waypoint_error: worst waypoint miss (rad) or
    start/end speed (rad/s); knot_error: worst recursion mismatch relative to the motion.
    """

    certified: bool
    status: str
    worst: str
    worst_ratio: float
    ratios: dict[str, np.ndarray]
    waypoint_error: float
    knot_error: float
    joint_names: tuple[str, ...]
    tool_speed: Optional[float] = None

    def __str__(self) -> str:
        lines = [
            f"{self.status}: worst {self.worst} at {self.worst_ratio:.5f} x its limit (tolerance {TOLERANCE})",
            f"waypoint error {self.waypoint_error:.3g} (tolerance {WAYPOINT_TOLERANCE:g}), "
            f"knot error {self.knot_error:.3g} (tolerance {KNOT_TOLERANCE:g})",
        ]
        width = max(len(k) for k in self.ratios)
        cols = [max(7, len(name)) for name in self.joint_names]
        lines.append(" " * width + "  " + "  ".join(name.rjust(c) for name, c in zip(self.joint_names, cols)))
        for key, r in self.ratios.items():
            lines.append(key.ljust(width) + "  " + "  ".join(f"{v:.4f}".rjust(c) for v, c in zip(r, cols)))
        if self.tool_speed is not None:
            lines.append(f"tool speed (one value, the point on its frame): {self.tool_speed:.4f}")
        return "\n".join(lines)


def _waypoint_error(trajectory: Trajectory, W: np.ndarray) -> float:
    """Worst waypoint miss (rad) and start/end speed (rad/s); inf if the indices are malformed."""
    idx = trajectory.waypoint_index
    if len(idx) != len(W) or idx[0] != 0 or idx[-1] != trajectory.M or np.any(np.diff(idx) < 0):
        return float("inf")
    miss = np.abs(trajectory.q[idx] - W).max()
    return float(max(miss, np.abs(trajectory.qd[[0, -1]]).max()))


def _knot_error(trajectory: Trajectory) -> float:
    """Worst mismatch of the knots re-integrated from their left neighbours, over max(1, |q|, |qd| T)."""
    dt = trajectory.dt[:, None]
    q, qd = trajectory.q, trajectory.qd
    q_next, qd_next, _ = trajectory.local(np.arange(trajectory.M), dt)
    error = max(np.abs(q_next - q[1:]).max(), np.abs(qd_next - qd[1:]).max())
    return float(error / max(1.0, np.abs(q).max(), np.abs(qd).max() * trajectory.T))


def _peak_ratios(limits: Limits, trajectory: Trajectory, samples: Samples) -> dict:
    """Per-joint max |x| / peak for position (about the range's middle), velocity, acceleration, torque."""
    lower, upper = np.asarray(limits.position_lower), np.asarray(limits.position_upper)
    # the parabola's vertex inside an interval is the extreme position between samples
    qd, qdd = trajectory.qd[:-1], trajectory.qdd
    vertex = np.clip(np.divide(-qd, qdd, out=np.zeros_like(qdd), where=qdd != 0), 0.0, trajectory.dt[:, None])
    q_vertex, _, _ = trajectory.local(np.arange(trajectory.M), vertex)
    q = np.concatenate([samples.q.reshape(-1, trajectory.n), q_vertex])
    checks = {
        "position": (q - (lower + upper) / 2, (upper - lower) / 2),
        "velocity": (samples.qd, limits.velocity_peak),
        "acceleration": (qdd, limits.acceleration_peak),
        "torque": (samples.tau, limits.torque_peak),
    }
    return {k: np.abs(x).reshape(-1, trajectory.n).max(axis=0) / np.asarray(bound) for k, (x, bound) in checks.items()}


def _rms_ratios(limits: Limits, trajectory: Trajectory, samples: Samples, rest_torque) -> dict:
    """Per-joint RMS / limit for every whole-trajectory and window RMS limit (rest_torque: `_cumulative`)."""
    ratios = {}
    for kind in _RMS_KINDS:
        rms_limits = getattr(limits, f"{kind}_rms")
        if not rms_limits:
            continue
        F = _cumulative(trajectory, samples, kind, rest_torque)
        for key, bound in rms_limits.items():
            if key == WHOLE:
                ratios[f"{kind} rms whole"] = F.whole_rms() / np.asarray(bound)
            else:
                ratios[f"{kind} rms {key}s"] = F.window_rms(float(key))[1].max(axis=0) / np.asarray(bound)
    return ratios


def _tool_speed_ratio(robot: Robot, limits: Limits, trajectory: Trajectory, samples: Samples) -> Optional[float]:
    """Worst |v| / peak of the tool-speed limit's point over the samples (each interval against its
    segment's peak), or None without that limit."""
    ts = limits.tool_speed
    if ts is None:
        return None
    ts.check_segments(trajectory.N)
    v = point_velocity64(robot, samples.q, samples.qd, ts.frame_name(robot), ts.point)  # (M, S+1, 3)
    peak = ts.segment_peaks(trajectory.N)[_payload.interval_segments(trajectory.waypoint_index, trajectory.M)]
    return float(np.max(np.linalg.norm(v, axis=-1) / peak[:, None]))


def certify(robot: Robot, limits: Limits, W, trajectory: Trajectory, substeps: int = 16,
            payload=None) -> Certificate:
    """Certify ``trajectory`` against ``limits`` and the waypoints, in float64 (docs/certification.md).

    The executed motion is re-evaluated from its knots at ``substeps + 1`` points per
    interval, independently of the planner's model. Certified when every waypoint is hit
    within 1e-6 rad, the start and end velocity are within 1e-6 rad/s of rest, the knots obey
    the constant-acceleration recursion within 1e-9 (relative), and every peak and RMS figure
    is at most 1.001 x its limit.

    Args:
        robot: the `Robot` (its float64 inverse dynamics gives the torque).
        limits: the `Limits` to check.
        W: (N+1, n) waypoints, rad.
        trajectory: the `Trajectory` to check.
        substeps: samples per interval minus one, even and >= 16.
        payload: the payload of every segment (as for `tg.plan`) to check the motion with; default
            (None) the trajectory's own (``trajectory.payload``, recorded by the planner and in its
            files); ``()`` checks it as carrying nothing.

    Returns:
        A `Certificate`: status, the worst constraint and its ratio, every ratio per joint.

    Raises:
        ValueError: if the arrays do not fit together (joint counts, non-increasing knot times).
    """
    robot = _payload.base_robot(robot)
    if payload is not None:
        trajectory = dataclasses.replace(trajectory, payload=_payload.segment_payloads(payload or None, trajectory.N))
        for p in trajectory.payload:
            if p is not None:
                p.validate(robot)
    return certify_many(robot, limits, np.asarray(W, dtype=np.float64)[None], [trajectory], substeps)[0]


def certify_many(robot: Robot, limits: Limits, W, trajectories, substeps: int = 16) -> list:
    """Certify B trajectories, each against its own path: `certify` of every one, faster for a batch.

    The inverse dynamics of all of them run in one call when they share their intervals and payloads
    (as the paths of one `tg.plan` batch do); otherwise each is certified alone.

    Args:
        robot: the `Robot`.
        limits: the `Limits` to check.
        W: (B, N+1, n) waypoints, rad, one path per trajectory.
        trajectories: B `Trajectory`, each checked with its own payload (``trajectory.payload``).
        substeps: samples per interval minus one, even and >= 16.

    Returns:
        A list of B `Certificate`.

    Raises:
        ValueError: as `certify`, or if there are not as many paths as trajectories.
    """
    W = np.asarray(W, dtype=np.float64)
    robot = _payload.base_robot(robot)
    if len(W) != len(trajectories):
        raise ValueError(f"{len(W)} paths for {len(trajectories)} trajectories")
    if not trajectories:
        return []
    for Wb, trajectory in zip(W, trajectories):
        if Wb.ndim != 2 or Wb.shape[1] != trajectory.n or trajectory.n != robot.n:
            raise ValueError(f"waypoints {Wb.shape}, trajectory ({trajectory.n} joints) and robot ({robot.n}) do not match")
        if trajectory.M < 1 or not np.all(trajectory.dt > 0):
            raise ValueError("trajectory knot times must be strictly increasing, with at least one interval")
    first = trajectories[0]
    alike = all(tr.M == first.M and np.array_equal(tr.waypoint_index, first.waypoint_index)
                and _payload.payloads_to_list(tr.payload) == _payload.payloads_to_list(first.payload)
                for tr in trajectories)
    if not alike:
        return [certify_many(robot, limits, Wb[None], [tr], substeps)[0] for Wb, tr in zip(W, trajectories)]
    # a diverged motion's figures overflow to inf or NaN, which fail every check (not x <= tolerance): no warnings
    with np.errstate(over="ignore", invalid="ignore"):
        samples = _interval_samples(robot, trajectories, substeps)
        rest = _rest_torques(robot, trajectories, W) if limits.torque_rms else [None] * len(trajectories)
        return [_certificate(robot, limits, Wb, tr, smp, r) for Wb, tr, smp, r in zip(W, trajectories, samples, rest)]


def _certificate(robot: Robot, limits: Limits, W, trajectory: Trajectory, samples: Samples, rest_torque) -> Certificate:
    """The certificate of one trajectory from its samples (`_interval_samples`) and rest torque."""
    ratios = {**_peak_ratios(limits, trajectory, samples), **_rms_ratios(limits, trajectory, samples, rest_torque)}
    key, joint = max(((k, int(np.argmax(r))) for k, r in ratios.items()), key=lambda kj: ratios[kj[0]][kj[1]])
    worst_ratio = float(ratios[key][joint])
    worst = f"{key}, joint {robot.joint_names[joint]}"
    tool = _tool_speed_ratio(robot, limits, trajectory, samples)
    if tool is not None and tool > worst_ratio:
        worst, worst_ratio = f"tool speed of {limits.tool_speed.frame_name(robot)}", tool
    waypoint_error, knot_error = _waypoint_error(trajectory, W), _knot_error(trajectory)
    if not knot_error <= KNOT_TOLERANCE:
        status = "inconsistent_knots"
    elif not waypoint_error <= WAYPOINT_TOLERANCE:
        status = "misses_waypoints"
    elif not worst_ratio <= TOLERANCE:
        status = "violates_limits"
    else:
        status = "certified"
    return Certificate(
        certified=status == "certified",
        status=status,
        worst=worst,
        worst_ratio=worst_ratio,
        ratios=ratios,
        waypoint_error=waypoint_error,
        knot_error=knot_error,
        joint_names=robot.joint_names,
        tool_speed=tool,
    )
