"""TOPP-RA baseline (``toppra``): the peak-limit planner the paper compares TOTG-C with.

TOPP-RA (Pham and Pham 2018) time-parameterises a fixed geometric path. Here the path is
toppra's cubic spline through the waypoints (``SplineInterpolator``, not-a-knot, path
parameter s = cumulative joint-space distance between waypoints, so the spline passes
through every waypoint), and the constraints are the joint velocity, acceleration and torque
peaks (torque by Pinocchio's RNEA, the same dynamics as the planner's), each times ``scale``.
TOPP-RA bounds them at its gridpoints; it knows nothing of position limits or RMS limits.

To measure it with the same float64 certifier as TOTG-C, the TOPP-RA motion is converted to
this package's :class:`~totgc_jax.trajectory.Trajectory` (constant acceleration per interval):
``intervals`` knots in all (default 1024: every conversion has the same shapes, so the
certifier's inverse dynamics compiles once), spread over the path segments in proportion
to their durations so that every waypoint's time is a knot; at every knot the velocity is
TOPP-RA's, and the acceleration of each interval is the velocity change over it. Positions
are rolled out from W[0] (trapezoidal in velocity), so they follow the spline to about 1e-5
rad, not to the certifier's 1e-6 waypoint tolerance: the certificate's status is then
``misses_waypoints`` while its ratios to every peak and RMS limit are still exact for the
converted motion. Compare TOPP-RA by those ratios (``certificate.ratios``), not by status.

Differences from the paper's set-up: the paper's TOPP-RA path is not specified; a stop
(repeated consecutive waypoints) is dropped here, because the spline needs distinct ones.
"""
from __future__ import annotations

import dataclasses
import logging
from typing import Optional

import numpy as np

from ..certify import TOLERANCE, Certificate, certify
from ..limits import Limits
from ..robot import Robot
from ..robot.library import pinocchio_model
from ..trajectory import Trajectory

#: knots of the converted trajectory (fixed, so that all conversions share compiled shapes)
INTERVALS = 1024
#: TOPP-RA gridpoints along the path (plus the waypoints)
GRIDPOINTS = 400


class ToppraError(RuntimeError):
    """TOPP-RA found no parameterisation (limits it cannot meet on the spline)."""


@dataclasses.dataclass(frozen=True)
class ToppraResult:
    """A TOPP-RA plan converted to a Trajectory and certified against the full limits.

    T: duration (s); scale: the factor TOPP-RA's peaks were multiplied by; trajectory: the
    converted motion; certificate: :func:`~totgc_jax.certify` against the limits passed in
    (unscaled, with their RMS limits); rms_ok: every RMS ratio <= 1.001 (certify's tolerance);
    solves: TOPP-RA runs it took (bisection steps for :func:`reduced_peak_toppra`).
    """

    T: float
    scale: float
    trajectory: Trajectory
    certificate: Certificate
    rms_ok: bool
    solves: int = 1


def rms_ratio(cert: Certificate) -> float:
    """Largest ratio to any RMS limit (0 when there is none)."""
    return max([float(np.max(r)) for k, r in cert.ratios.items() if " rms " in k], default=0.0)


def _distinct(W: np.ndarray) -> np.ndarray:
    keep = np.concatenate([[True], np.any(np.abs(np.diff(W, axis=0)) > 1e-12, axis=1)])
    return W[keep]


class _Path:
    """The spline through W (distinct consecutive waypoints) and its path parameter at them."""

    def __init__(self, W: np.ndarray):
        import toppra as ta

        Wd = _distinct(W)
        if len(Wd) < 2:
            raise ToppraError("TOPP-RA needs at least two distinct waypoints")
        self.ss = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(Wd, axis=0), axis=1))])
        self.spline = ta.SplineInterpolator(self.ss, Wd)
        self.W = Wd


def _inverse_dynamics(robot: Robot):
    import pinocchio as pin

    model = pinocchio_model(robot)
    data = model.createData()
    return lambda q, qd, qdd: np.array(pin.rnea(model, data, q, qd, qdd))


def _solve(path: _Path, inv_dyn, limits: Limits, scale: float, gridpoints: int):
    """TOPP-RA's ParametrizeConstAccel trajectory and its times at the waypoints."""
    import toppra.algorithm as algo
    import toppra.constraint as constraint

    v = np.asarray(limits.velocity_peak, dtype=float) * scale
    a = np.asarray(limits.acceleration_peak, dtype=float) * scale
    tau = np.asarray(limits.torque_peak, dtype=float) * scale
    interp = constraint.DiscretizationType.Interpolation
    cons = [
        constraint.JointVelocityConstraint(np.stack([-v, v], axis=1)),
        constraint.JointAccelerationConstraint(np.stack([-a, a], axis=1), discretization_scheme=interp),
        constraint.JointTorqueConstraint(inv_dyn, np.stack([-tau, tau], axis=1), np.zeros(len(tau)),
                                         discretization_scheme=interp),
    ]
    grid = np.unique(np.concatenate([np.linspace(0.0, path.ss[-1], gridpoints), path.ss]))
    instance = algo.TOPPRA(cons, path.spline, gridpoints=grid, parametrizer="ParametrizeConstAccel")
    logging.getLogger("toppra").setLevel(logging.ERROR)  # a failed parameterisation is our ToppraError
    traj = instance.compute_trajectory(0.0, 0.0)
    if traj is None:
        raise ToppraError(f"TOPP-RA found no parameterisation at {scale:.3f} x the peak limits")
    t_waypoints = traj._ts[np.searchsorted(grid, path.ss)]  # ss are gridpoints
    return traj, t_waypoints


def _split(durations: np.ndarray, total: int) -> np.ndarray:
    """Integers >= 1 summing to ``total``, proportional to ``durations`` (largest remainder)."""
    raw = durations / durations.sum() * (total - len(durations))
    m = np.floor(raw).astype(int) + 1
    m[np.argsort(raw - np.floor(raw))[::-1][: total - m.sum()]] += 1
    return m


def to_trajectory(robot: Robot, traj, t_waypoints: np.ndarray, q0, intervals: int = INTERVALS) -> Trajectory:
    """Constant-acceleration Trajectory following a toppra trajectory (see the module docstring)."""
    m = _split(np.diff(t_waypoints), intervals)
    t = np.concatenate([[0.0]] + [np.linspace(a, b, k + 1)[1:] for a, b, k in zip(t_waypoints[:-1], t_waypoints[1:], m)])
    qd = np.asarray(traj(t, 1), dtype=float)
    qd[[0, -1]] = 0.0  # rest to rest (TOPP-RA's path velocity is 0 at both ends)
    dt = np.diff(t)
    qdd = np.diff(qd, axis=0) / dt[:, None]
    return Trajectory.from_motion(robot, q0, dt, qdd, np.concatenate([[0], np.cumsum(m)]))


def plan_toppra(
    robot: Robot,
    limits: Limits,
    W,
    scale: float = 1.0,
    gridpoints: int = GRIDPOINTS,
    intervals: int = INTERVALS,
    _cache: Optional[dict] = None,
) -> ToppraResult:
    """TOPP-RA through waypoints W (N+1, n) with velocity, acceleration and torque peaks x ``scale``.

    The result is certified against ``limits`` unscaled (RMS limits included). Raises
    :class:`ToppraError` when TOPP-RA finds no parameterisation.
    """
    if not 0.0 < scale:
        raise ValueError(f"scale must be > 0, got {scale}")
    W = np.asarray(W, dtype=float)
    cache = _cache if _cache is not None else {}
    if "path" not in cache:
        cache["path"] = _Path(W)
        cache["inv_dyn"] = _inverse_dynamics(robot)
    path = cache["path"]
    traj, t_wp = _solve(path, cache["inv_dyn"], limits, scale, gridpoints)
    ours = to_trajectory(robot, traj, t_wp, W[0], intervals)
    cert = certify(robot, limits, path.W, ours)
    return ToppraResult(ours.T, float(scale), ours, cert, rms_ratio(cert) <= TOLERANCE)


def reduced_peak_toppra(
    robot: Robot,
    limits: Limits,
    W,
    resolution: float = 0.005,
    gridpoints: int = GRIDPOINTS,
    intervals: int = INTERVALS,
) -> ToppraResult:
    """TOPP-RA with its peaks reduced just enough that its motion meets every RMS limit.

    Bisection on the common peak scale in (0, 1] (the paper used a fixed 70%): the largest
    scale, to ``resolution``, whose converted trajectory has every RMS ratio <= 1.001
    (certify's tolerance). Returns the full-peak plan when that already meets them. Raises
    :class:`ToppraError` if even 2% of the peaks does not.
    """
    cache: dict = {}
    full = plan_toppra(robot, limits, W, 1.0, gridpoints, intervals, cache)
    if full.rms_ok:
        return full
    solves = 1
    # a first guess from the RMS ratio (torque RMS falls about with the square of the speed-up)
    lo_res, hi = None, 1.0
    guess = float(np.clip(1.0 / rms_ratio(full.certificate), 0.05, 0.95))
    lo = guess
    while True:
        solves += 1
        try:
            r = plan_toppra(robot, limits, W, lo, gridpoints, intervals, cache)
        except ToppraError:
            r = None
        if r is not None and r.rms_ok:
            lo_res = r
            break
        hi = lo
        lo *= 0.7
        if lo < 0.02:
            raise ToppraError("TOPP-RA meets the RMS limits at no peak scale down to 2%")
    while hi - lo > resolution:
        mid = 0.5 * (lo + hi)
        solves += 1
        try:
            r = plan_toppra(robot, limits, W, mid, gridpoints, intervals, cache)
        except ToppraError:
            r = None
        if r is not None and r.rms_ok:
            lo, lo_res = mid, r
        else:
            hi = mid
    return dataclasses.replace(lo_res, solves=solves)
