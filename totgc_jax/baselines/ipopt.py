"""Reference planner: the constraint model of docs/constraint-model.md as one NLP, solved by IPOPT.

Decision variables (multiple shooting): segment durations ``Delta_t`` (N,), the
accelerations ``u`` (M, n), the knot states ``q, qd`` (M+1, n) tied by the
double-integrator recursion (equality constraints), the torque at every node over its
peak (n, 9M), lifted: tied to the inverse dynamics by equalities, so that the torque
peak is a variable bound and the RMS terms are polynomials of it; and, for velocity and
torque when they carry RMS limits, the cumulative integral ``F`` of x^2 at the 2M+1
cell boundaries (tied to the Boole cell integrals of the nodes by equalities).
Waypoints, the start and end at rest, the velocity peak (qd is linear inside an
interval, so its extremes are at knots), the acceleration and torque peaks are variable
bounds. Every other constraint is divided by its limit (docs "Scaling"):

- position at the 7 interior nodes of every interval (knots: variable bounds);
- RMS over the whole motion: ``F(T) / T <= rms^2``;
- RMS windows ``[t, t + w]`` and ``[t - w, t]`` for every node t (4 per cell),
  with F at the free edge s integrating each cell's 5-node interpolant of x^2 over its exact
  overlap and rest padding:
  ``F(s) = x_rest0^2 min(s, 0) + sum_c L_c sum_k f_ck w_k(clip((s - b_c) / L_c, 0, 1)) + x_restN^2 max(s - T, 0)``
  (min/max, no smoothing; w_k: problem.constraints.PARTIAL_CELL).

The graph is MX over three small SX functions, each mapped: the inverse dynamics of one
interval, the position rows and cell integrals of one interval, and one window row. CasADi
then differentiates each small function once; the same model written as one SX graph took
minutes to differentiate at M = 90 (the cost grows as graph size x Jacobian colours).

Window rows. There are 8C per joint and window limit, most far from their limit. The
NLP carries only those whose mean square has reached SCREEN (0.5) of the limit's square
at the start point; after each solve every window is evaluated exactly, and if one left
out exceeds its limit, all those at SCREEN or more join and IPOPT restarts from the
solution and its multipliers (0 for the new rows). At the end every window left out is
within its limit, hence inactive: the result is a KKT point of the model with all windows.

Window bands. Summed over all C = 2M cells, every window row depends on every
cell of its joint (dense KKT rows, many Jacobian colours). With ``window_band=B`` the
sum runs over the 2B+1 cells around the cell that holds the edge at a reference point
(the cells before count fully, through F at the band's first boundary; those after not
at all): the same function wherever the edge stays inside its band; outside, F goes on
linearly with x^2 at the band's end (a guess, so that leaving is no shortcut). After each solve, a row whose edge left its band and that is active, or whose exact
window exceeds the limit, gets its band re-centred on the solution and IPOPT restarts
from it; a row that left but is inactive in both forms changes nothing. Inside its band
a row equals the all-cell one near the solution (values and derivatives), so the result
is a KKT point of the exact, all-cell model. ``window_band=None`` sums over all cells.

Exact Hessian (IPOPT's default) rather than L-BFGS: 3-4x fewer iterations and
faster overall on the same problems (with this formulation, on a 4-waypoint path of
benchmarks/planner_vs_ipopt.py, set A: L-BFGS stopped after 1066 iterations with
"Infeasible_Problem_Detected", the exact Hessian converged in 37).

The reference is slow by design (exact min/max overlaps, IPOPT on CPU): it
checks the JAX planner's optimality, it is not a planner. benchmarks/ipopt_profile.py
times it.
"""
from __future__ import annotations

import dataclasses
import time
from typing import Optional, Sequence, Union

import casadi as ca
import numpy as np

from ..limits import WHOLE, Limits
from ..robot import payload as _payload
from ..robot.model import Robot
from ..trajectory import Trajectory
from ..problem.constraints import PARTIAL_CELL
from .casadi_dynamics import inverse_dynamics_casadi, inverse_dynamics_function

#: nodes per interval, at fractions 0, 1/8, ..., 1 of its length (two 5-point Boole cells)
NODES = 9
#: Boole's rule on a cell of length L (5 nodes): integral = L * (_BOOLE @ f)
_BOOLE = PARTIAL_CELL.sum(axis=1)
#: lower bound on a segment duration, s
MIN_DURATION = 1e-3
#: the initial guess's segment durations are this times the slowest joint's rest-to-rest time
SAFETY_FACTOR = 1.5
#: default half-width of a window band, in cells (module docstring); measured with 16 instead, on
#: a 5-waypoint path, 5 intervals per segment: Jacobian 0.55 s instead of 0.08 s, Hessian 0.26 s, not 0.11 s
WINDOW_BAND = 4
#: most IPOPT solves of the full problem while window rows are added and window bands re-centred
MAX_ROUNDS = 6
#: a window enters the NLP once its mean square reaches this fraction of its limit's square (module docstring)
SCREEN = 0.5
#: a window left out of the NLP may exceed its limit's square by this (relative) at the solution
VIOLATION_TOL = 1e-8
#: a window row within this of its limit counts as active (then its edge must lie in its band)
ACTIVE_TOL = 1e-6
#: IPOPT options of a later round, which starts from the last solution and its multipliers
RESTART_OPTIONS = {
    "warm_start_init_point": "yes",
    "mu_init": 1e-6,
    "warm_start_bound_push": 1e-9,
    "warm_start_slack_bound_push": 1e-9,
    "warm_start_mult_bound_push": 1e-9,
}
_KINDS = ("velocity", "torque")


@dataclasses.dataclass(frozen=True)
class IpoptResult:
    """Outcome of :func:`solve_ipopt`.

    T: duration (s); durations: segment durations (N,) s; qdd: accelerations (M, n);
    trajectory: the executed motion rolled out from (durations, qdd).
    success: IPOPT's return status of the last solve is a success, no active window row has
    its edge outside its band and no window left out of the NLP exceeds its limit; ipopt_status: that
    status, or "Window_Rows_Not_Settled"; iterations: IPOPT iterations on the full problem,
    all rounds; rounds: full solves (> 1 when window rows were added or bands re-centred);
    warm_start_iterations: on the peak-only warm starts (0 without). wall_time: total s, warm
    start included; build_time: s spent building the full NLPs; warm_start_time: s of the
    warm start (build and solve).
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
    rounds: int = 1


def segment_intervals(intervals_per_segment: Union[int, Sequence[int]], N: int) -> np.ndarray:
    """Intervals per segment M_i as an (N,) int array, from one int or N ints >= 1."""
    given = np.broadcast_to(np.asarray(intervals_per_segment), (N,))
    Ms = given.astype(int)
    if np.any(Ms < 1) or not np.array_equal(Ms, given):
        raise ValueError(
            f"intervals_per_segment must be positive integers (one, or one per segment), got {intervals_per_segment!r}"
        )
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
    """Simple start: every segment rest-to-rest.

    Durations: SAFETY_FACTOR x the slowest joint's trapezoid time (velocity and
    acceleration peaks only; at least 0.1 s). Accelerations: per segment, the
    minimal-norm piecewise-constant profile on its M_i intervals that moves from
    rest to rest by W_i - W_{i-1} (a linear ramp). Returns durations (N,), u (M, n).
    """
    d = np.diff(W, axis=0)
    v, a = np.asarray(limits.velocity_peak), np.asarray(limits.acceleration_peak)
    durations = np.maximum(SAFETY_FACTOR * rest_to_rest_time(d, v, a).max(axis=1), 0.1)
    u = []
    for Mi, Ti, di in zip(Ms, durations, d):
        h = Ti / Mi
        # final velocity: sum_k u_k h = 0; final position: sum_k u_k (M_i - k - 1/2) h^2 = d
        A = np.stack([np.full(Mi, h), (Mi - np.arange(Mi) - 0.5) * h**2])
        u.append(np.linalg.pinv(A) @ np.stack([np.zeros_like(di), di]))
    return durations, np.concatenate(u)


def rollout(q0: np.ndarray, h: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Knot positions and velocities (M+1, n) of the double integrator from rest at q0."""
    zero = np.zeros((1, len(q0)))
    qd = np.concatenate([zero, np.cumsum(u * h[:, None], axis=0)])
    q = q0 + np.concatenate([zero, np.cumsum(qd[:-1] * h[:, None] + 0.5 * u * h[:, None] ** 2, axis=0)])
    return q, qd


def _interval_functions(robot: Robot, limits: Limits) -> tuple[ca.Function, ca.Function]:
    """Two SX functions of one interval (q0, qd0, u (n,), h), apart so that derivatives of the cheap one skip the other.

    torque: -> ID(q, qd, u) / tau_peak at the 9 nodes (n, 9).
    cells, with the lifted tau (n, 9) (torque over its peak) as a 5th input: -> q at the 7 interior
    nodes scaled to [-1, 1] (n, 7); then for x = qd / v_peak (1..6) and x = tau (7..12): the
    Boole integral of x^2 over each of the 2 cells (n, 2) and the coefficients A_1..A_5 (n, 2 each)
    of the integral over the fraction theta of a cell, sum_p A_p theta^p (its 5-node interpolant of x^2).
    """
    n = robot.n
    q0, qd0, u = (ca.SX.sym(s, n) for s in ("q0", "qd0", "u"))
    h, tau = ca.SX.sym("h"), ca.SX.sym("tau", n, NODES)
    rnea = inverse_dynamics_function(robot)
    s = h * ca.DM(np.arange(NODES) / (NODES - 1)).T  # (1, 9) local node times
    Q = ca.repmat(q0, 1, NODES) + ca.mtimes(qd0, s) + 0.5 * ca.mtimes(u, s**2)
    V = ca.repmat(qd0, 1, NODES) + ca.mtimes(u, s)
    tau_peak, v_peak, lo, hi = (
        np.asarray(v, dtype=float) for v in (limits.torque_peak, limits.velocity_peak, limits.position_lower, limits.position_upper)
    )

    def columns(v, k):  # (n,) numbers as k equal columns
        return ca.repmat(ca.DM(v), 1, k)

    ID = ca.horzcat(*[rnea(Q[:, j], V[:, j], u) for j in range(NODES)]) / columns(tau_peak, NODES)
    out = [(Q[:, 1:-1] - columns(0.5 * (hi + lo), NODES - 2)) / columns(0.5 * (hi - lo), NODES - 2)]
    for x in (V / columns(v_peak, NODES), tau):
        cells = [x[:, 0:5] ** 2, x[:, 4:9] ** 2]  # x^2 at the 5 nodes of each cell
        for weights in (_BOOLE, *PARTIAL_CELL[:, 1:].T):
            out.append(0.5 * h * ca.horzcat(*[ca.mtimes(f, ca.DM(weights)) for f in cells]))
    return ca.Function("torque", [q0, qd0, u, h], [ID]), ca.Function("cells", [q0, qd0, u, h, tau], out)


def _window_function(w: float, width: int) -> ca.Function:
    """One window row in SX, the mean square of x over its limit's square.

    Inputs: (frac, sign, rest0, restN, factor, before, after): the fixed edge t at the fraction
    frac of its cell, sign +1 for [t, t + w] and -1 for [t - w, t], x^2 at rest before 0 and after
    T, F's unit over the limit's square, 1 where the band starts after 0 / ends before T (else 0);
    (b, L, T) of t's cell; F and A_1..A_5 (5,) of t's cell; F at the band's first boundary; b, L
    (width,) and A (5 width,: A_p of the band's m-th cell at p width + m) of the band's cells.
    Cells before the band count fully (through F), those after not at all; inside a cell the
    integral follows its interpolant over the exact overlap (min/max). An edge outside the band
    (where it does not reach 0 or T) extends F linearly with x^2 at the band's end: a C^1 guess
    instead of a constant, which would make the window look lighter and invite IPOPT to push
    the edge out. Inside the band the extension vanishes with its derivatives.
    """
    const, edge, F_t0, A_t, F_b0, b, L, A = (
        ca.SX.sym(name, k) for name, k in (("const", 7), ("edge", 3), ("F_t0", 1), ("A_t", 5), ("F_b0", 1),
                                           ("b", width), ("L", width), ("A", 5 * width)))
    frac, sign, rest0, restN, factor, before, after = ca.vertsplit(const)

    def partial(coefficients, theta):  # Horner
        out = 0.0
        for a in reversed(coefficients):
            out = (out + a) * theta
        return out

    F_t = F_t0 + partial(ca.vertsplit(A_t), frac)
    s = edge[0] + frac * edge[1] + sign * w
    F_s = rest0 * ca.fmin(s, 0) + restN * ca.fmax(s - edge[2], 0) + F_b0
    x2_first = A[0] / L[0]  # x^2 at the band's ends: d/ds of the first / last cell's integral there
    x2_last = sum((p + 1) * A[p * width + width - 1] for p in range(5)) / L[width - 1]
    F_s = F_s - before * x2_first * ca.fmax(b[0] - s, 0) + after * x2_last * ca.fmax(s - b[width - 1] - L[width - 1], 0)
    for m in range(width):
        theta = ca.fmin(ca.fmax(s - b[m], 0), L[m]) / L[m]
        F_s = F_s + partial([A[p * width + m] for p in range(5)], theta)
    return ca.Function("window", [const, edge, F_t0, A_t, F_b0, b, L, A], [sign * (F_s - F_t) * factor / w])


# ---------------------------------------------------------------- window bands (numeric)


def _node_times(b):
    """Times (4C+1,) of the nodes (4 node spacings per cell) from the cell boundaries b (C+1,)."""
    return np.append((b[:-1, None] + np.arange(4) / 4.0 * np.diff(b)[:, None]).ravel(), b[-1])


def _window_edges(b: np.ndarray, w: float) -> np.ndarray:
    """Free edges (8C,) of the windows [t, t + w] (t a node before T), then [t - w, t] (t a node after 0)."""
    t = _node_times(b)
    return np.concatenate([t[:-1] + w, t[1:] - w])


def _edge_cells(b: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Index of the cell holding each time s (before 0: cell 0; after T: the last)."""
    return np.clip(np.searchsorted(b, s, side="right") - 1, 0, len(b) - 2)


def _band_starts(b: np.ndarray, w: float, width: int) -> np.ndarray:
    """First cell of each edge's band of ``width`` cells, centred on the edge's cell at boundaries b."""
    C = len(b) - 1
    return np.clip(_edge_cells(b, _window_edges(b, w)) - width // 2, 0, C - width)


def _outside_bands(b: np.ndarray, w: float, starts: np.ndarray, width: int, edges=slice(None)) -> np.ndarray:
    """Whether each of the ``edges`` (all, or indices) lies outside its band of ``width`` cells from ``starts``."""
    k = _edge_cells(b, _window_edges(b, w))[edges]
    return (k < starts) | (k > starts + width - 1)


# ---------------------------------------------------------------- the NLP


class _Constraints:
    """Constraint blocks g with their scalar bounds."""

    def __init__(self):
        self.g, self.lb, self.ub = [], [], []

    def add(self, g, lb: float, ub: float):
        g = ca.vec(g)
        self.g.append(g)
        self.lb.append(np.full(g.shape[0], lb))
        self.ub.append(np.full(g.shape[0], ub))

    def vectors(self):
        return ca.vertcat(*self.g), np.concatenate(self.lb), np.concatenate(self.ub)


def _take(X, index: np.ndarray):
    """X's entries at the column-major linear ``index`` (k, P): MX for a symbolic X, else numbers."""
    if isinstance(X, ca.MX):
        return ca.reshape(ca.vec(X)[index.ravel(order="F").tolist()], *index.shape)
    return np.asarray(X).ravel(order="F")[index]


class _NLP:
    """The model for one (robot, limits, W, M_i), and IPOPT on it with a chosen set of window rows.

    Variables x (blocks, in this order): Delta_t (N,); u (n, M); knots q, qd (n, M+1);
    tau (n, 9 M): the torque at every node over its peak, lifted (tied to the inverse
    dynamics by equalities, so its peak is a bound and the windows see a polynomial of it);
    F_velocity, F_torque (n, 2M+1) where that quantity has RMS limits, in units of
    peak^2 s (so F ~ T). g: the fixed constraints (dynamics, lifted torque, position,
    cumulative integrals, whole RMS), then the window rows of :attr:`rows` (:meth:`build`).
    MX over small SX functions, each mapped: the inverse dynamics and the cells of one interval
    (:func:`_interval_functions`), one window row (:func:`_window_function`).
    """

    def __init__(self, robot, limits, W, Ms):
        start = time.perf_counter()
        n, N, M = robot.n, len(Ms), int(Ms.sum())
        self.W, self.n, self.N, self.M, self.C = W, n, N, M, 2 * M
        self.waypoint_index = np.concatenate([[0], np.cumsum(Ms)])
        seg = np.repeat(np.arange(N), Ms)
        self.S = np.zeros((M, N))  # interval lengths h = S @ Delta_t
        self.S[np.arange(M), seg] = 1.0 / Ms[seg]
        rms_kinds = [kind for kind in _KINDS if getattr(limits, f"{kind}_rms")]
        shapes = {"Delta_t": (N, 1), "u": (n, M), "q": (n, M + 1), "qd": (n, M + 1), "tau": (n, NODES * M)}
        shapes.update({f"F_{kind}": (n, self.C + 1) for kind in rms_kinds})
        sizes = np.cumsum([0] + [r * c for r, c in shapes.values()])
        self.shapes, self.x = shapes, ca.MX.sym("x", int(sizes[-1]))
        Dt, U, Q, V, TAU, *Fs = (ca.reshape(self.x[sizes[i] : sizes[i + 1]], *shape) for i, shape in enumerate(shapes.values()))
        h = ca.mtimes(ca.DM(self.S), Dt).T  # (1, M)
        L = ca.reshape(ca.repmat(0.5 * h, 2, 1), 1, self.C)  # cell lengths, in time order
        b = ca.horzcat(ca.MX(1, 1), ca.cumsum(L, 1))  # cell boundaries (1, C+1)
        base = _payload.base_robot(robot)
        self.cells = _interval_functions(base, limits)[1].map(M)
        # the torque of segment i's intervals with its payload (one mapped function per distinct payload)
        self.segment_robots = [_payload.segment_robot64(robot, i) for i in range(N)]
        torque, self._segment_torque = {}, []
        for i, r in enumerate(self.segment_robots):
            key = id(robot.payloads[i]) if isinstance(robot, _payload.LoadedRobot) else None
            if key not in torque:
                torque[key] = _interval_functions(r, limits)[0]
            self._segment_torque.append(torque[key].map(int(Ms[i])))
        ID = self.torque(Q[:, :-1], V[:, :-1], U, h)
        position, *cells = self.cells(Q[:, :-1], V[:, :-1], U, h, TAU)

        con = _Constraints()
        con.add(Q[:, 1:] - Q[:, :-1] - V[:, :-1] * ca.repmat(h, n, 1) - 0.5 * U * ca.repmat(h**2, n, 1), 0.0, 0.0)
        con.add(V[:, 1:] - V[:, :-1] - U * ca.repmat(h, n, 1), 0.0, 0.0)
        con.add(TAU - ID, 0.0, 0.0)  # |tau| <= peak: bounds on TAU
        con.add(position, -1.0, 1.0)
        zero = np.zeros(n)
        G0, GN = (np.asarray(inverse_dynamics_casadi(self.segment_robots[i], W[i], zero, zero)).ravel() ** 2
                  for i in (0, -1))
        rest = {"velocity": (zero, zero), "torque": (G0, GN)}
        self.sources = [b, L]  # what window rows are gathered from: b, L, then F, A_1..A_5 per kind
        self.windows = []  # per window limit: w, index of its F in sources, rest0, restN, factor
        for kind, F in zip(rms_kinds, Fs):
            I, A = cells[6 * _KINDS.index(kind)], cells[6 * _KINDS.index(kind) + 1 : 6 * _KINDS.index(kind) + 6]
            con.add(F[:, 1:] - F[:, :-1] - I, 0.0, 0.0)  # F_0 = 0 is a bound
            self.sources += [F, *A]
            peak = np.asarray(getattr(limits, f"{kind}_peak"), dtype=float)
            for key, limit in getattr(limits, f"{kind}_rms").items():
                factor = (peak / np.asarray(limit, dtype=float)) ** 2  # F is in units of peak^2 s
                if key == WHOLE:
                    con.add(F[:, -1] / b[:, -1] * ca.DM(factor), -np.inf, 1.0)
                else:
                    self.windows.append((float(key), len(self.sources) - 6, *(r / peak**2 for r in rest[kind]), factor))
        self.g, self.lbg, self.ubg = con.vectors()
        self.source_values = ca.Function("sources", [self.x], self.sources)
        self.lbx, self.ubx = self._variable_bounds(limits)
        self.rows = [np.zeros(0, int) for _ in self.windows]  # chosen pairs joint * 8C + edge, sorted
        self.solver, self.bands, self.built_rows = None, [], []
        self.build_time = time.perf_counter() - start

    def torque(self, q0, qd0, u, h):
        """ID / tau_peak at the 9 nodes of every interval (n, 9 M), each segment's intervals with its payload."""
        k = self.waypoint_index
        cols = lambda X, i, per=1: X[:, int(k[i]) * per:int(k[i + 1]) * per]
        return ca.horzcat(*[f(cols(q0, i), cols(qd0, i), cols(u, i), cols(h, i)) for i, f in enumerate(self._segment_torque)])

    def _window_rows(self, sources, window, pairs, starts, width):
        """Rows (1, P) of one window limit at the pairs (joint * 8C + edge), bands from ``starts``; MX or numbers."""
        w, i, rest0, restN, factor = window
        n, C, K = self.n, self.C, 4 * self.C
        b, L, F, A = sources[0], sources[1], sources[i], sources[i + 1 : i + 6]
        joints, edges = pairs // (2 * K), pairs % (2 * K)
        forward = edges < K
        node = np.where(forward, edges, edges - K + 1)  # the fixed edge t
        cell = np.minimum(node // 4, C - 1)
        band = starts[None, :] + np.arange(width)[:, None]  # (width, P)
        at_t, at_band = joints + n * cell, joints + n * band
        const = np.stack([(node - 4 * cell) / 4.0, np.where(forward, 1.0, -1.0), rest0[joints], restN[joints],
                          factor[joints], starts > 0, starts + width < C])
        args = [
            const,
            ca.vertcat(_take(b, cell[None]), _take(L, cell[None]), _take(b, np.full((1, len(pairs)), C))),
            _take(F, at_t[None]),
            ca.vertcat(*[_take(a, at_t[None]) for a in A]),
            _take(F, (joints + n * starts)[None]),
            _take(b, band),
            _take(L, band),
            ca.vertcat(*[_take(a, at_band) for a in A]),
        ]
        return _window_function(w, width).map(len(pairs))(*args)

    def window_ratios(self, x) -> list:
        """Every window's mean square over its limit's square at x, (n 8C,) per window limit, by pair."""
        if not self.windows:
            return []
        sources = [np.asarray(v) for v in self.source_values(x)]
        b, E = sources[0].ravel(), 8 * self.C
        pairs = np.arange(self.n * E)
        cells = [_edge_cells(b, _window_edges(b, win[0]))[pairs % E] for win in self.windows]
        return [np.asarray(self._window_rows(sources, win, pairs, c, 1)).ravel() for win, c in zip(self.windows, cells)]

    def screen(self, x) -> None:
        """Add to :attr:`rows` every window whose mean square at x is at least SCREEN x its limit's square."""
        for i, r in enumerate(self.window_ratios(x)):
            self.rows[i] = np.union1d(self.rows[i], np.flatnonzero(r >= SCREEN))

    def check(self, sol) -> tuple[bool, bool]:
        """At an IPOPT solution: (a window left out exceeds its limit, a window row must be re-centred).

        A row whose edge left its band must be re-centred only if it is active in the NLP or its
        exact window exceeds the limit: otherwise it is inactive in both, and the solution is a
        KKT point of the model with all windows, exact, all the same.
        """
        exact = self.window_ratios(sol["x"])
        rows = np.split(np.asarray(sol["g"]).ravel()[len(self.lbg) :], np.cumsum([len(p) for p in self.built_rows])[:-1])
        b, E = self.boundaries(self.unpack(sol["x"])[0]), 8 * self.C
        violated = recentre = False
        for (w, *_), ratio, pairs, g, (starts, width) in zip(self.windows, exact, self.built_rows, rows, self.bands):
            violated |= bool(np.any(np.delete(ratio, pairs) > 1.0 + VIOLATION_TOL))
            binding = (g > 1.0 - ACTIVE_TOL) | (ratio[pairs] > 1.0 + VIOLATION_TOL)
            recentre |= bool(np.any(_outside_bands(b, w, starts, width, pairs % E) & binding))
        return violated, recentre

    def build(self, reference, window_band, ipopt_options) -> None:
        """The IPOPT solver with the window rows of :attr:`rows`, bands centred at ``reference`` durations."""
        start = time.perf_counter()
        width = self.C if window_band is None else min(2 * window_band + 1, self.C)
        self.built_rows = [r.copy() for r in self.rows]
        self.bands, rows = [], []
        for window, pairs in zip(self.windows, self.built_rows):
            starts = _band_starts(self.boundaries(reference), window[0], width)[pairs % (8 * self.C)]
            self.bands.append((starts, width))
            if len(pairs):
                rows.append(ca.vec(self._window_rows(self.sources, window, pairs, starts, width)))
        g = ca.vertcat(self.g, *rows)
        extra = g.shape[0] - len(self.lbg)
        self.lbg_all = np.concatenate([self.lbg, np.full(extra, -np.inf)])
        self.ubg_all = np.concatenate([self.ubg, np.full(extra, 1.0)])
        nlp = {"x": self.x, "f": ca.sum1(self.x[: self.N]), "g": g}
        self.solver = ca.nlpsol("totgc_ipopt", "ipopt", nlp, ipopt_options)
        self.build_time += time.perf_counter() - start

    def boundaries(self, durations) -> np.ndarray:
        """Cell boundaries (C+1,) s at the given segment durations."""
        L = np.repeat(self.S @ durations / 2.0, 2)
        return np.concatenate([[0.0], np.cumsum(L)])

    def _variable_bounds(self, limits):
        """lbx, ubx: waypoints, start and end at rest, velocity, acceleration and torque peaks, F_0 = 0."""
        n, M, C = self.n, self.M, self.C
        q_lo = np.tile(np.asarray(limits.position_lower, dtype=float)[:, None], (1, M + 1))
        q_hi = np.tile(np.asarray(limits.position_upper, dtype=float)[:, None], (1, M + 1))
        q_lo[:, self.waypoint_index] = q_hi[:, self.waypoint_index] = self.W.T
        v = np.tile(np.asarray(limits.velocity_peak, dtype=float)[:, None], (1, M + 1))
        v[:, [0, -1]] = 0.0
        a = np.tile(np.asarray(limits.acceleration_peak, dtype=float)[:, None], (1, M))
        bounds = {
            "Delta_t": (np.full(self.N, MIN_DURATION), np.full(self.N, np.inf)),
            "u": (-a, a),
            "q": (q_lo, q_hi),
            "qd": (-v, v),
            "tau": (np.full((n, NODES * M), -1.0), np.full((n, NODES * M), 1.0)),
        }
        for name in self.shapes:  # F >= 0 follows from its definition: no bound (it would be degenerate)
            if name.startswith("F_"):
                F_lo, F_hi = np.full((n, C + 1), -np.inf), np.full((n, C + 1), np.inf)
                F_lo[:, 0] = F_hi[:, 0] = 0.0
                bounds[name] = (F_lo, F_hi)
        lo, hi = zip(*(bounds[name] for name in self.shapes))
        return np.concatenate([x.ravel(order="F") for x in lo]), np.concatenate([x.ravel(order="F") for x in hi])

    def pack(self, durations, u):
        """x from durations (N,) and u (M, n): knot states rolled out, the lifted torque and F at them."""
        h = self.S @ durations
        q, qd = rollout(self.W[0], h, u)
        args = [q.T[:, :-1], qd.T[:, :-1], u.T, h[None, :]]
        tau = self.torque(*args)
        cells = self.cells(*args, tau)[1:]
        values = {"Delta_t": durations, "u": u.T, "q": q.T, "qd": qd.T, "tau": tau}
        for name in self.shapes:
            if name.startswith("F_"):
                I = np.asarray(cells[6 * _KINDS.index(name[2:])])
                values[name] = np.hstack([np.zeros((self.n, 1)), np.cumsum(I, axis=1)])
        return np.concatenate([np.ravel(np.asarray(values[name]), order="F") for name in self.shapes])

    def unpack(self, x):
        """durations (N,) and u (M, n) from x."""
        x = np.asarray(x).ravel()
        return x[: self.N], x[self.N : self.N + self.M * self.n].reshape(self.M, self.n)

    def _window_ids(self, rows) -> np.ndarray:
        """Window rows as one sorted id per row (window limit, joint, edge), in g's order."""
        size = self.n * 8 * self.C
        return np.concatenate([np.zeros(0, int)] + [i * size + r for i, r in enumerate(rows)])

    def solve(self, durations, u, previous=None):
        """Run IPOPT from (durations, u), or from ``previous``, a solution of this model with fewer or as many rows.

        Returns durations, u, IPOPT's stats and the solution (x, multipliers and the rows it had).
        """
        start = {"x0": self.pack(durations, u)}
        if previous is not None:  # the multipliers of the rows it had; 0 for the rows added since
            lam_g = np.zeros(len(self.lbg_all))
            old = np.asarray(previous["lam_g"]).ravel()
            nf = len(self.lbg)
            lam_g[:nf] = old[:nf]
            lam_g[nf + np.searchsorted(self._window_ids(self.built_rows), self._window_ids(previous["rows"]))] = old[nf:]
            start = {"x0": previous["x"], "lam_x0": previous["lam_x"], "lam_g0": lam_g}
        sol = self.solver(**start, lbx=self.lbx, ubx=self.ubx, lbg=self.lbg_all, ubg=self.ubg_all)
        sol = {**sol, "rows": self.built_rows}
        return (*self.unpack(sol["x"]), self.solver.stats(), sol)


def default_ipopt_options(max_iter: int = 3000, tol: float = 1e-8, print_level: int = 0) -> dict:
    """casadi.nlpsol options; IPOPT's own under "ipopt"."""
    return {
        "ipopt": {"max_iter": max_iter, "tol": tol, "print_level": print_level, "mu_strategy": "adaptive", "sb": "yes"},
        "print_time": False,
    }


def _solve_rounds(nlp: _NLP, durations, u, window_band, options, restart_options):
    """IPOPT on ``nlp`` from (durations, u), adding windows that exceed their limit and re-centring bands.

    Returns durations, u, the last IPOPT stats, iterations (all rounds), rounds, settled.
    """
    nlp.screen(nlp.pack(durations, u))
    iterations, previous = 0, None
    for rounds in range(1, MAX_ROUNDS + 1):
        nlp.build(durations, window_band, options if previous is None else restart_options)
        durations, u, stats, previous = nlp.solve(durations, u, previous)
        iterations += int(stats["iter_count"])
        violated, recentre = nlp.check(previous)
        if not (violated or recentre):
            return durations, u, stats, iterations, rounds, True
        if violated:
            nlp.screen(previous["x"])
    return durations, u, stats, iterations, rounds, False


def solve_ipopt(
    robot: Robot,
    limits: Limits,
    W,
    intervals_per_segment: Union[int, Sequence[int]] = 10,
    warm_start: bool = True,
    max_iter: int = 3000,
    tol: float = 1e-8,
    print_level: int = 0,
    window_band: Optional[int] = WINDOW_BAND,
    ipopt_options: Optional[dict] = None,
    payload=None,
) -> IpoptResult:
    """Time-optimal trajectory through the waypoints W (N+1, n) under ``limits``, by IPOPT.

    warm_start: first solve the peak-only problem (paper eq. 16) on M'_i =
    :func:`warm_start_intervals` intervals per segment from :func:`initial_guess`; its
    accelerations repeated M_i / M'_i times give the same motion on the full grid. Where
    there are RMS limits and the coarse grid is coarser, the peak-only problem on the full
    grid follows from there (measured on a 10-waypoint path, M'_i = 2: the coarse T was 15.0 s,
    the fine peak-only 11.15 s, the optimum 11.17 s), and the full problem starts from the
    last solution: its window rows and bands are then chosen near its optimum. Without the
    warm start, or if the coarse solve fails, the full problem starts from :func:`initial_guess`.
    window_band: half-width in cells of the window bands (module docstring); None:
    every window sums over all cells. ipopt_options: IPOPT options (name -> value)
    overriding :func:`default_ipopt_options` in every solve. payload: one per segment, as for
    ``tg.plan`` (the torque of each segment's intervals and the rest torques carry it). The
    tool-speed limit is not modelled here (a ValueError).
    """
    start = time.perf_counter()
    W = np.asarray(W, dtype=float)
    if W.ndim != 2 or W.shape[0] < 2 or W.shape[1] != robot.n:
        raise ValueError(f"W must have shape (N+1, {robot.n}) with N >= 1, got {W.shape}")
    if limits.tool_speed is not None:
        raise ValueError("the IPOPT reference does not model the tool-speed limit")
    robot = _payload.load(robot, payload, W.shape[0] - 1)
    Ms = segment_intervals(intervals_per_segment, W.shape[0] - 1)
    options = default_ipopt_options(max_iter, tol, print_level)
    options["ipopt"].update(ipopt_options or {})
    restart_options = {**options, "ipopt": {**options["ipopt"], **RESTART_OPTIONS}}

    warm_time, warm_iterations = 0.0, 0
    durations, u = initial_guess(W, Ms, limits)
    if warm_start:
        Mw = warm_start_intervals(Ms)
        grids = [Mw] + ([Ms] if (limits.velocity_rms or limits.torque_rms) and np.any(Mw < Ms) else [])
        point = initial_guess(W, Mw, limits)
        for grid in grids:  # peak-only: on the coarse grid, then on the full one
            peak = _NLP(robot, limits.peak_only(), W, grid)
            peak.build(None, window_band, options)
            dw, uw, stats, _ = peak.solve(*point)
            warm_iterations += int(stats["iter_count"])
            if not stats["success"]:
                break
            durations, u = point = dw, np.repeat(uw, np.repeat(Ms // grid, grid), axis=0)
        warm_time = time.perf_counter() - start

    nlp = _NLP(robot, limits, W, Ms)
    durations, u, stats, iterations, rounds, settled = _solve_rounds(nlp, durations, u, window_band, options, restart_options)
    trajectory = Trajectory.from_motion(robot, W[0], nlp.S @ durations, u, nlp.waypoint_index)
    return IpoptResult(
        T=float(np.sum(durations)),
        durations=durations,
        qdd=u,
        trajectory=trajectory,
        success=bool(stats["success"]) and settled,
        ipopt_status=str(stats["return_status"]) if settled else "Window_Rows_Not_Settled",
        iterations=iterations,
        wall_time=time.perf_counter() - start,
        build_time=nlp.build_time,
        warm_start_time=warm_time,
        warm_start_iterations=warm_iterations,
        rounds=rounds,
    )
