"""Reference planner: the constraint model of docs/constraint-model.md as one NLP, solved by IPOPT.

Decision variables: segment durations ``Delta_t`` (N,), accelerations ``u`` (M, n),
and, multiple-shooting style, the knot states ``q, qd`` (M+1, n) with the
double-integrator recursion as equality constraints. Waypoints, the start at
rest and the final rest are variable bounds on the knot states, as are the
velocity peak (qd is linear in an interval, so its extremes are at knots) and the
acceleration peak. Everything else is a constraint ``g`` with bounds, divided by
its limit (CONTRACT section 2, docs/constraint-model.md "Scaling"):

- position at the 7 interior nodes of every interval (the knots are variable bounds);
- torque at all 9 nodes of every interval, with that interval's acceleration;
- RMS over the whole motion, per joint, for velocity and torque;
- RMS windows with the exact piecewise-linear cumulative integral (min/max overlap
  of every cell with every window edge), for windows starting and ending at each of
  the 2M+1 cell boundaries, with rest padding outside [0, T].

The windows make the reference slow (O(M^2) expressions): it is a check of the JAX
planner's optimality, not a planner.
"""
from __future__ import annotations

import dataclasses
import time
from typing import Optional, Sequence, Union

import casadi as ca
import jax
import numpy as np

from ..limits import Limits
from ..robot.model import Robot
from ..trajectory import Trajectory
from .casadi_dynamics import inverse_dynamics_function

#: nodes per interval, at fractions 0, 1/8, ..., 1 of its length (two 5-point Boole cells)
NODES = 9
#: Boole's rule on a cell of 4 node spacings h/8: integral = h * (_BOOLE @ f)
_BOOLE = np.array([7.0, 32.0, 12.0, 32.0, 7.0]) / 180.0
#: lower bound on a segment duration, s
MIN_DURATION = 1e-3
#: the initial guess's segment durations are this times the slowest joint's rest-to-rest time
SAFETY_FACTOR = 1.5


@dataclasses.dataclass(frozen=True)
class IpoptResult:
    """Outcome of :func:`solve_ipopt`.

    T: duration (s); durations: segment durations (N,) s; qdd: accelerations (M, n);
    trajectory: the executed motion rolled out from (durations, qdd);
    success / ipopt_status / iterations: IPOPT's verdict and iteration count on the
    full problem (warm_start_iterations: on the peak-only warm start, 0 without);
    wall_time: total s, warm start included; build_time: s to build the full NLP;
    warm_start_time: s spent on the warm start (its build and solve).
    """

    T: float
    durations: np.ndarray
    qdd: np.ndarray
    trajectory: Trajectory
    success: bool
    ipopt_status: str
    iterations: int
    wall_time: float
    build_time: float
    warm_start_time: float
    warm_start_iterations: int = 0


def segment_intervals(intervals_per_segment: Union[int, Sequence[int]], N: int) -> np.ndarray:
    """Intervals per segment M_i as an (N,) int array (from one int or N ints >= 1)."""
    Ms = np.broadcast_to(np.asarray(intervals_per_segment), (N,)).astype(int)
    if np.any(Ms < 1) or not np.array_equal(Ms, np.broadcast_to(np.asarray(intervals_per_segment), (N,))):
        raise ValueError(f"intervals_per_segment must be positive integers (one, or one per segment), got {intervals_per_segment!r}")
    return Ms


def warm_start_intervals(Ms: np.ndarray) -> np.ndarray:
    """M'_i of the warm start: the smallest divisor >= 2 of M_i (M_i itself when prime; 1 stays 1).

    That is M_i / k for the largest divisor k <= M_i / 2, so M_i / M'_i is an integer
    (paper eq. 16) and the coarse problem is as small as it can be with >= 2 intervals.
    """
    return np.array([next(d for d in range(2, m + 1) if m % d == 0) if m > 1 else 1 for m in Ms])


def rest_to_rest_time(d: np.ndarray, v: np.ndarray, a: np.ndarray) -> np.ndarray:
    """Time of a rest-to-rest move by |d| with velocity peak v and acceleration peak a (trapezoid/triangle)."""
    d = np.abs(d)
    return np.where(d * a < v**2, 2.0 * np.sqrt(d / a), d / v + v / a)


def initial_guess(W: np.ndarray, Ms: np.ndarray, limits: Limits) -> tuple[np.ndarray, np.ndarray]:
    """Simple start: each segment rest-to-rest.

    Durations: SAFETY_FACTOR x the slowest joint's trapezoid time (velocity and
    acceleration peaks only; at least 0.1 s). Accelerations: per segment the
    minimal-norm piecewise-constant profile over its M_i intervals that moves from
    rest to rest by W_i - W_{i-1} (a linear ramp).
    Returns durations (N,) and u (M, n).
    """
    d = np.diff(W, axis=0)
    v, a = np.asarray(limits.velocity_peak), np.asarray(limits.acceleration_peak)
    durations = np.maximum(SAFETY_FACTOR * rest_to_rest_time(d, v, a).max(axis=1), 0.1)
    u = []
    for Mi, Ti, di in zip(Ms, durations, d):
        h = Ti / Mi
        k = np.arange(Mi)
        # final velocity sum(u) h = 0, final position sum(u (M_i - k - 1/2)) h^2 = d
        A = np.stack([np.full(Mi, h), (Mi - k - 0.5) * h**2])
        u.append(np.linalg.pinv(A) @ np.stack([np.zeros_like(di), di]))
    return durations, np.concatenate(u)


def rollout(q0: np.ndarray, h: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Knot positions and velocities (M+1, n) of the double integrator from rest at q0."""
    zero = np.zeros((1, len(q0)))
    qd = np.concatenate([zero, np.cumsum(u * h[:, None], axis=0)])
    q = q0 + np.concatenate([zero, np.cumsum(qd[:-1] * h[:, None] + 0.5 * u * h[:, None] ** 2, axis=0)])
    return q, qd


def _interval_function(robot: Robot) -> ca.Function:
    """One interval (q0, qd0, u, h) -> node positions, velocities, torques (n, 9), cell integrals of qd^2, tau^2 (n, 2)."""
    n = robot.n
    q0, qd0, u = (ca.SX.sym(s, n) for s in ("q0", "qd0", "u"))
    h = ca.SX.sym("h")
    rnea = inverse_dynamics_function(robot)
    s = h * ca.DM(np.arange(NODES) / (NODES - 1)).T  # (1, 9) local node times
    Q = ca.repmat(q0, 1, NODES) + ca.mtimes(qd0, s) + 0.5 * ca.mtimes(u, s**2)
    V = ca.repmat(qd0, 1, NODES) + ca.mtimes(u, s)
    TAU = ca.horzcat(*[rnea(Q[:, j], V[:, j], u) for j in range(NODES)])

    def cells(f):
        return h * ca.horzcat(ca.mtimes(f[:, 0:5], _BOOLE), ca.mtimes(f[:, 4:9], _BOOLE))

    return ca.Function("interval", [q0, qd0, u, h], [Q, V, TAU, cells(V**2), cells(TAU**2)])


def _gravity64(robot: Robot, q: np.ndarray) -> np.ndarray:
    """Gravity torque G(q) (n,) in float64."""
    with jax.enable_x64(True):
        return np.asarray(robot.gravity(np.asarray(q, dtype=np.float64)), dtype=np.float64)


class _Constraints:
    """Accumulates constraint blocks g with their bounds."""

    def __init__(self):
        self.g, self.lb, self.ub = [], [], []

    def add(self, g, lb, ub):
        g = ca.vec(g)
        self.g.append(g)
        self.lb.append(np.broadcast_to(np.asarray(lb, dtype=float).reshape(-1, 1) if np.ndim(lb) else lb, g.shape).ravel(order="F"))
        self.ub.append(np.broadcast_to(np.asarray(ub, dtype=float).reshape(-1, 1) if np.ndim(ub) else ub, g.shape).ravel(order="F"))

    def vectors(self):
        return ca.vertcat(*self.g), np.concatenate(self.lb), np.concatenate(self.ub)


# ---------------------------------------------------------------- constraint families
# Matrices are (n, K): one row per joint, so per-joint limits broadcast as (n, 1).


def _dynamics(con, Q, V, U, h):
    """Double-integrator recursion between the knot states (multiple shooting)."""
    h = ca.repmat(h, Q.shape[0], 1)
    con.add(Q[:, 1:] - Q[:, :-1] - V[:, :-1] * h - 0.5 * U * h**2, 0.0, 0.0)
    con.add(V[:, 1:] - V[:, :-1] - U * h, 0.0, 0.0)


def _position(con, q_nodes, limits):
    """lower <= q <= upper at the interior nodes (1..7) of every interval, scaled to [-1, 1]."""
    lo, hi = np.asarray(limits.position_lower), np.asarray(limits.position_upper)
    mid, half = 0.5 * (hi + lo), 0.5 * (hi - lo)
    interior = [j for j in range(q_nodes.shape[1]) if j % NODES not in (0, NODES - 1)]
    con.add((q_nodes[:, interior] - mid[:, None]) / half[:, None], -1.0, 1.0)


def _torque(con, tau_nodes, limits):
    """|tau| <= tau_peak at every node."""
    con.add(tau_nodes / np.asarray(limits.torque_peak)[:, None], -1.0, 1.0)


def _window_mean_squares(I, L, T, rest0, restN, w):
    """Mean square of x over the windows [b_c, b_c + w] (c < C) and [b_c - w, b_c] (c > 0), (n, 2C).

    I: cell integrals of x^2 (n, C); L: cell lengths (1, C); rest0, restN: x^2 at rest
    before 0 and after T (n, 1). F, the cumulative integral, is linear inside each cell
    and continues with the rest densities outside [0, T]; at a free window edge
    F(s) = rest0 min(s, 0) + sum_c rho_c clip(s - b_c, 0, L_c) + restN max(s - T, 0).
    The windows [-w, 0] and [T, T + w] lie wholly at rest: constants, left out.
    """
    n, C = I.shape
    b = ca.horzcat(ca.MX(1, 1), ca.cumsum(L, 1))  # (1, C+1) cell boundaries, b_C = T
    F_b = ca.horzcat(ca.MX(n, 1), ca.cumsum(I, 1))  # F at the boundaries, exact
    rho = I / ca.repmat(L, n, 1)

    def F(s):  # s: (1, E) free edges -> (n, E)
        E = s.shape[1]
        overlap = ca.fmin(ca.fmax(ca.repmat(s.T, 1, C) - ca.repmat(b[:, :-1], E, 1), 0), ca.repmat(L, E, 1))
        return ca.mtimes(rho, overlap.T) + ca.mtimes(rest0, ca.fmin(s, 0)) + ca.mtimes(restN, ca.fmax(s - T, 0))

    forward = F(b[:, :-1] + w) - F_b[:, :-1]
    backward = F_b[:, 1:] - F(b[:, 1:] - w)
    return ca.horzcat(forward, backward) / w


def _rms(con, I, L, T, rest0, restN, rms: dict):
    """RMS limits of one quantity: whole motion and every window, as mean square / rms^2 <= 1."""
    for key, limit in rms.items():
        scale = 1.0 / np.asarray(limit, dtype=float)[:, None] ** 2
        if key == "whole":
            con.add(ca.sum2(I) / T * scale, -np.inf, 1.0)
        else:
            con.add(_window_mean_squares(I, L, T, rest0, restN, float(key)) * scale, -np.inf, 1.0)


# ---------------------------------------------------------------- the NLP


class _NLP:
    """The NLP for one (robot, limits, W, M_i).

    Variables (blocks, in this order): Delta_t (N,); u (n, M); knot states q, qd
    (n, M+1); and for velocity and torque, when they have RMS limits, the cell
    integrals of x^2 divided by the peak^2, y (n, 2M), tied to the nodes by
    equality constraints. Lifting y keeps every window constraint a function of y
    and Delta_t alone; without it each window row depends on every torque node,
    and building and evaluating the derivatives costs ~100x more.
    """

    def __init__(self, robot: Robot, limits: Limits, W: np.ndarray, Ms: np.ndarray, ipopt_options: dict):
        start = time.perf_counter()
        n, N, M = robot.n, len(Ms), int(Ms.sum())
        self.W, self.n, self.N, self.M = W, n, N, M
        self.waypoint_index = np.concatenate([[0], np.cumsum(Ms)])
        seg = np.repeat(np.arange(N), Ms)
        self.S = np.zeros((M, N))  # interval lengths h = S @ Delta_t
        self.S[np.arange(M), seg] = 1.0 / Ms[seg]
        self.interval = _interval_function(robot).map(M)

        Dt = ca.MX.sym("Delta_t", N)
        U, Q, V = ca.MX.sym("u", n, M), ca.MX.sym("q", n, M + 1), ca.MX.sym("qd", n, M + 1)
        self.blocks = {"Delta_t": Dt, "u": U, "q": Q, "qd": V}
        h = ca.mtimes(ca.DM(self.S), Dt).T  # (1, M)
        T = ca.sum1(Dt)
        q_nodes, _, tau_nodes, *integrals = self.interval(Q[:, :-1], V[:, :-1], U, h)
        L = ca.reshape(ca.repmat(0.5 * h, 2, 1), 1, 2 * M)  # cell lengths (1, 2M), in time order

        con = _Constraints()
        _dynamics(con, Q, V, U, h)
        _position(con, q_nodes, limits)
        _torque(con, tau_nodes, limits)
        G0, GN = (_gravity64(robot, W[i])[:, None] ** 2 for i in (0, -1))
        rest = {"velocity": (np.zeros((n, 1)), np.zeros((n, 1))), "torque": (G0, GN)}
        self.peak2 = {}
        for kind, I in zip(("velocity", "torque"), integrals):
            rms = getattr(limits, f"{kind}_rms")
            if rms:
                peak2 = np.asarray(getattr(limits, f"{kind}_peak"), dtype=float)[:, None] ** 2
                Y = self.blocks[f"y_{kind}"] = ca.MX.sym(f"y_{kind}", n, 2 * M)
                self.peak2[kind] = peak2
                con.add(I / peak2 - Y, 0.0, 0.0)
                _rms(con, Y * ca.repmat(peak2, 1, 2 * M), L, T, *(ca.DM(r) for r in rest[kind]), rms)
        g, self.lbg, self.ubg = con.vectors()

        self.lbx, self.ubx = self._variable_bounds(limits)
        x = ca.vertcat(*[ca.vec(b) for b in self.blocks.values()])
        self.solver = ca.nlpsol("totgc_ipopt", "ipopt", {"x": x, "f": T, "g": g}, ipopt_options)
        self.build_time = time.perf_counter() - start

    def _variable_bounds(self, limits):
        """lbx, ubx: waypoints, start and end at rest, velocity and acceleration peaks, y >= 0."""
        n, M = self.n, self.M
        q_lo = np.tile(np.asarray(limits.position_lower, dtype=float)[:, None], (1, M + 1))
        q_hi = np.tile(np.asarray(limits.position_upper, dtype=float)[:, None], (1, M + 1))
        q_lo[:, self.waypoint_index] = q_hi[:, self.waypoint_index] = self.W.T
        v = np.tile(np.asarray(limits.velocity_peak, dtype=float)[:, None], (1, M + 1))
        v[:, [0, -1]] = 0.0
        a = np.tile(np.asarray(limits.acceleration_peak, dtype=float)[:, None], (1, M))
        bounds = {"Delta_t": (np.full(self.N, MIN_DURATION), np.full(self.N, np.inf)),
                  "u": (-a, a), "q": (q_lo, q_hi), "qd": (-v, v)}
        for kind in self.peak2:  # y >= 0 follows from its definition: a bound would be degenerate where x ~ 0
            bounds[f"y_{kind}"] = (np.full((n, 2 * M), -np.inf), np.full((n, 2 * M), np.inf))
        lo, hi = zip(*(bounds[name] for name in self.blocks))
        return np.concatenate([b.ravel(order="F") for b in lo]), np.concatenate([b.ravel(order="F") for b in hi])

    def pack(self, durations, u):
        """x from durations (N,) and u (M, n): knot states rolled out, y evaluated at them."""
        h = self.S @ durations
        q, qd = rollout(self.W[0], h, u)
        values = {"Delta_t": durations, "u": u.T, "q": q.T, "qd": qd.T}
        integrals = self.interval(q.T[:, :-1], qd.T[:, :-1], u.T, h[None, :])[3:]
        for kind, I in zip(("velocity", "torque"), integrals):
            if kind in self.peak2:
                values[f"y_{kind}"] = np.asarray(I) / self.peak2[kind]
        return np.concatenate([np.ravel(values[name], order="F") for name in self.blocks])

    def unpack(self, x):
        """durations (N,) and u (M, n) from x."""
        x = np.asarray(x).ravel()
        return x[: self.N], x[self.N : self.N + self.M * self.n].reshape(self.M, self.n)

    def solve(self, durations, u):
        """Run IPOPT from (durations, u); returns (durations, u, stats)."""
        sol = self.solver(x0=self.pack(durations, u), lbx=self.lbx, ubx=self.ubx, lbg=self.lbg, ubg=self.ubg)
        return (*self.unpack(sol["x"]), self.solver.stats())


def default_ipopt_options(max_iter: int = 3000, tol: float = 1e-8, print_level: int = 0) -> dict:
    """casadi.nlpsol options: IPOPT's under "ipopt"."""
    return {
        "ipopt": {
            "max_iter": max_iter,
            "tol": tol,
            "print_level": print_level,
            "mu_strategy": "adaptive",
            "sb": "yes",
        },
        "print_time": False,
    }


def solve_ipopt(
    robot: Robot,
    limits: Limits,
    W,
    intervals_per_segment: Union[int, Sequence[int]] = 10,
    warm_start: bool = True,
    max_iter: int = 3000,
    tol: float = 1e-8,
    print_level: int = 0,
    ipopt_options: Optional[dict] = None,
) -> IpoptResult:
    """Time-optimal trajectory through the waypoints W (N+1, n) under ``limits``, by IPOPT.

    warm_start: first solve the peak-only problem (paper eq. 16) on M'_i =
    :func:`warm_start_intervals` intervals per segment from :func:`initial_guess`,
    then start the full problem from its durations and its accelerations repeated
    M_i / M'_i times (the same motion). Without it (or if the warm start fails) the
    full problem starts from :func:`initial_guess`.
    ipopt_options: extra IPOPT options (name -> value), overriding the defaults of
    :func:`default_ipopt_options` in both solves.
    """
    start = time.perf_counter()
    W = np.asarray(W, dtype=float)
    if W.ndim != 2 or W.shape[0] < 2 or W.shape[1] != robot.n:
        raise ValueError(f"W must have shape (N+1, {robot.n}) with N >= 1, got {W.shape}")
    Ms = segment_intervals(intervals_per_segment, W.shape[0] - 1)
    options = default_ipopt_options(max_iter, tol, print_level)
    options["ipopt"].update(ipopt_options or {})

    warm_time, warm_iterations = 0.0, 0
    durations, u = initial_guess(W, Ms, limits)
    if warm_start:
        Mw = warm_start_intervals(Ms)
        coarse = _NLP(robot, limits.peak_only(), W, Mw, options)
        dw, uw, stats = coarse.solve(*initial_guess(W, Mw, limits))
        warm_iterations = stats["iter_count"]
        if stats["success"]:
            durations, u = dw, np.repeat(uw, np.repeat(Ms // Mw, Mw), axis=0)
        warm_time = time.perf_counter() - start

    nlp = _NLP(robot, limits, W, Ms, options)
    durations, u, stats = nlp.solve(durations, u)
    trajectory = Trajectory.from_motion(robot, W[0], nlp.S @ durations, u, nlp.waypoint_index)
    return IpoptResult(
        T=float(np.sum(durations)),
        durations=durations,
        qdd=u,
        trajectory=trajectory,
        success=bool(stats["success"]),
        ipopt_status=str(stats["return_status"]),
        iterations=int(stats["iter_count"]),
        wall_time=time.perf_counter() - start,
        build_time=nlp.build_time,
        warm_start_time=warm_time,
        warm_start_iterations=int(warm_iterations),
    )
