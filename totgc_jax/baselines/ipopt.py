"""Reference planner: the constraint model of docs/constraint-model.md as one NLP, solved by IPOPT.

Decision variables (multiple shooting): segment durations ``Delta_t`` (N,), the
accelerations ``u`` (M, n), the knot states ``q, qd`` (M+1, n) tied by the
double-integrator recursion (equality constraints), and, for velocity and torque
when they carry RMS limits, the cumulative integral ``F`` of x^2 at the 2M+1 cell
boundaries (tied to the Boole cell integrals of the nodes by equalities).
Waypoints, the start and end at rest, the velocity peak (qd is linear inside an
interval, so its extremes are at knots) and the acceleration peak are variable
bounds. Every other constraint is divided by its limit (docs "Scaling"):

- position at the 7 interior nodes of every interval (knots: variable bounds);
- torque at all 9 nodes of every interval, with that interval's acceleration;
- RMS over the whole motion: ``F(T) / T <= rms^2``;
- RMS windows ``[t, t + w]`` and ``[t - w, t]`` for every node t (4 per cell),
  with F at the free edge s integrating each cell's 5-node interpolant of x^2 over its exact
  overlap and rest padding:
  ``F(s) = x_rest0^2 min(s, 0) + sum_c L_c sum_k f_ck w_k(clip((s - b_c) / L_c, 0, 1)) + x_restN^2 max(s - T, 0)``
  (min/max, no smoothing; w_k: problem.constraints.PARTIAL_CELL).

Window bands. Summed over all C = 2M cells, every window row depends on every
cell of its joint and IPOPT's KKT factorisation is dense in the cells (O(M^3)).
With ``window_band=B`` the sum runs over the 2B+1 cells around the cell that holds
the edge at a reference point (the cells before count fully, through F at the
band's first boundary; those after not at all): the same function wherever the
edge stays inside its band. After each solve the edges are checked against their
bands (an edge may not end in a band's outermost cell, unless the band reaches 0
or T); where one left, the bands are re-centred on the solution and IPOPT restarts
from it and its multipliers. The result is therefore a KKT point of the exact,
all-cell model. ``window_band=None`` sums over all cells (one solve, no check).
Measured on a 10-waypoint ur5 path, 10 intervals per segment (M = 90): half the
time per iteration with B = 16; from the peak-only warm start one round suffices.

Exact Hessian (IPOPT's default) rather than L-BFGS: 3-4x fewer iterations and
faster overall on the same problems.

The reference is slow by design (exact min/max overlaps, IPOPT on CPU): it
checks the JAX planner's optimality, it is not a planner.
"""
from __future__ import annotations

import dataclasses
import time
from typing import Optional, Sequence, Union

import casadi as ca
import jax
import numpy as np

from ..limits import WHOLE, Limits
from ..robot.model import Robot
from ..trajectory import Trajectory
from ..problem.constraints import PARTIAL_CELL
from .casadi_dynamics import inverse_dynamics_function

#: nodes per interval, at fractions 0, 1/8, ..., 1 of its length (two 5-point Boole cells)
NODES = 9
#: Boole's rule on a cell of 4 node spacings h/8: integral = h * (_BOOLE @ f)
_BOOLE = np.array([7.0, 32.0, 12.0, 32.0, 7.0]) / 180.0
#: lower bound on a segment duration, s
MIN_DURATION = 1e-3
#: the initial guess's segment durations are this times the slowest joint's rest-to-rest time
SAFETY_FACTOR = 1.5
#: default half-width of a window band, in cells (see the module docstring)
WINDOW_BAND = 16
#: most IPOPT solves of the full problem while window bands are re-centred
MAX_BAND_ROUNDS = 6
#: IPOPT options of a re-centred round, which starts from the last solution and its multipliers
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
    success: IPOPT's return status of the last solve is a success (and the window
    edges lie in their bands); ipopt_status: that status, or "Window_Bands_Not_Settled";
    iterations: IPOPT iterations on the full problem, all rounds; rounds: full solves
    (> 1 when window bands were re-centred); warm_start_iterations: on the peak-only
    warm start (0 without). wall_time: total s, warm start included; build_time: s
    spent building the full NLPs; warm_start_time: s of the warm start (build and solve).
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


def _gravity64(robot: Robot, q: np.ndarray) -> np.ndarray:
    """Gravity torque G(q) (n,) in float64."""
    with jax.enable_x64(True):
        return np.asarray(robot.gravity(np.asarray(q, dtype=np.float64)), dtype=np.float64)


def _interval_function(robot: Robot) -> ca.Function:
    """One interval (q0, qd0, u, h) -> node q, qd, tau (n, 9); cell integrals of qd^2, tau^2 (n, 2)."""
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


def _bands_hold(b: np.ndarray, w: float, starts: np.ndarray, width: int) -> bool:
    """Whether every edge lies in its band, off the band's outermost cells unless the band reaches 0 or T."""
    C = len(b) - 1
    k = _edge_cells(b, _window_edges(b, w))
    last = starts + width - 1
    return bool(np.all(((k > starts) | (starts == 0)) & ((k < last) | (last == C - 1)) & (k >= starts) & (k <= last)))


# ---------------------------------------------------------------- constraint families
# Matrices are (n, K), one row per joint; every bound is a scalar.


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


def _dynamics(con, Q, V, U, h):
    """Double-integrator recursion between the knot states."""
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


def _cumulative(con, F, integrals):
    """F (n, C+1), F[:, 0] = 0 (a bound), grows by each cell integral (n, C)."""
    con.add(F[:, 1:] - F[:, :-1] - integrals, 0.0, 0.0)


def _cell_nodes(X, C: int) -> list:
    """x at the 5 nodes of every cell: 5 matrices (n, C) from the interval nodes X (n, 9 M)."""
    cells = np.arange(C)
    return [X[:, ((cells // 2) * NODES + 4 * (cells % 2) + k).tolist()] for k in range(5)]


def _window_mean_squares(F, f_cells, b, L, rest0, restN, w, starts, width):
    """Mean square of x over the windows of :func:`_window_edges`, (n, 8C).

    F: cumulative integral at the cell boundaries (n, C+1); f_cells: x^2 at the 5 nodes
    of every cell (5 matrices (n, C), the unit of F per s); b: the boundaries (1, C+1),
    b_C = T; L: cell lengths (1, C); rest0, restN: x^2 at rest before 0 and after T
    (n, 1); starts (8C,), width: each free edge's band of cells (all cells: starts 0,
    width C). The integral up to a time inside a cell integrates the cell's 5-node
    interpolant of x^2 over the exact overlap (as the JAX model at temperature 0).
    The windows [-w, 0] and [T, T + w] lie wholly at rest: constants, left out.
    """
    n, C = F.shape[0], F.shape[1] - 1
    T = b[:, C]

    def partial(cell, theta):  # integral over the fraction theta (1, K) of the cells ``cell``: (n, K)
        out = 0.0
        for k in range(5):
            weight = 0.0  # Horner: integral over [0, theta] of the k-th node's basis polynomial
            for p in range(5, 0, -1):
                weight = (weight + PARTIAL_CELL[k, p]) * theta
            out = out + f_cells[k][:, cell] * ca.repmat(L[:, cell] * weight, n, 1)
        return out

    # node times (1, 4C+1) and the exact cumulative integral at them (n, 4C+1)
    cells = np.repeat(np.arange(C), 4).tolist()
    frac = ca.DM(np.tile(np.arange(4) / 4.0, C)).T
    t_nodes = ca.horzcat(b[:, cells] + frac * L[:, cells], T)
    F_nodes = ca.horzcat(F[:, cells] + partial(cells, frac), F[:, C])
    K = 4 * C
    s = ca.horzcat(t_nodes[:, :-1] + w, t_nodes[:, 1:] - w)  # (1, 2K) free edges
    F_s = F[:, starts.tolist()] + ca.mtimes(rest0, ca.fmin(s, 0)) + ca.mtimes(restN, ca.fmax(s - T, 0))
    for j in range(width):
        cell = (starts + j).tolist()
        F_s = F_s + partial(cell, ca.fmin(ca.fmax(s - b[:, cell], 0), L[:, cell]) / L[:, cell])
    forward = F_s[:, :K] - F_nodes[:, :-1]
    backward = F_nodes[:, 1:] - F_s[:, K:]
    return ca.horzcat(forward, backward) / w


def _rms(con, F, f_cells, b, L, rest0, restN, scale, rms: dict, bands: dict):
    """RMS limits of one quantity, as mean square / rms^2 <= 1; ``scale`` (n,): the unit of F, x^2 s."""
    T = b[:, -1]
    for key, limit in rms.items():
        factor = ca.DM(np.asarray(scale) / np.asarray(limit, dtype=float) ** 2)
        if key == WHOLE:
            con.add(F[:, -1] / T * factor, -np.inf, 1.0)
        else:
            ms = _window_mean_squares(F, f_cells, b, L, rest0, restN, float(key), *bands[float(key)])
            con.add(ms * ca.repmat(factor, 1, ms.shape[1]), -np.inf, 1.0)


# ---------------------------------------------------------------- the NLP


class _NLP:
    """The NLP for one (robot, limits, W, M_i), with window bands centred at ``reference`` durations.

    Variables (blocks, in this order): Delta_t (N,); u (n, M); knots q, qd (n, M+1);
    F_velocity, F_torque (n, 2M+1) where that quantity has RMS limits, in units of
    peak^2 s (so F ~ T).
    """

    def __init__(self, robot, limits, W, Ms, ipopt_options, window_band, reference):
        start = time.perf_counter()
        n, N, M = robot.n, len(Ms), int(Ms.sum())
        self.W, self.n, self.N, self.M, self.C = W, n, N, M, 2 * M
        self.waypoint_index = np.concatenate([[0], np.cumsum(Ms)])
        seg = np.repeat(np.arange(N), Ms)
        self.S = np.zeros((M, N))  # interval lengths h = S @ Delta_t
        self.S[np.arange(M), seg] = 1.0 / Ms[seg]
        self.interval = _interval_function(robot).map(M)
        self.width = self.C if window_band is None else min(2 * window_band + 1, self.C)
        windows = sorted({float(k) for kind in _KINDS for k in getattr(limits, f"{kind}_rms") if k != WHOLE})
        self.bands = {w: (_band_starts(self.boundaries(reference), w, self.width), self.width) for w in windows}

        Dt = ca.MX.sym("Delta_t", N)
        U, Q, V = ca.MX.sym("u", n, M), ca.MX.sym("q", n, M + 1), ca.MX.sym("qd", n, M + 1)
        self.blocks = {"Delta_t": Dt, "u": U, "q": Q, "qd": V}
        h = ca.mtimes(ca.DM(self.S), Dt).T  # (1, M)
        L = ca.reshape(ca.repmat(0.5 * h, 2, 1), 1, self.C)  # cell lengths, in time order
        b = ca.horzcat(ca.MX(1, 1), ca.cumsum(L, 1))  # cell boundaries (1, C+1)
        q_nodes, qd_nodes, tau_nodes, *integrals = self.interval(Q[:, :-1], V[:, :-1], U, h)

        con = _Constraints()
        _dynamics(con, Q, V, U, h)
        _position(con, q_nodes, limits)
        _torque(con, tau_nodes, limits)
        G0, GN = (_gravity64(robot, W[i]) ** 2 for i in (0, -1))
        rest = {"velocity": (np.zeros(n), np.zeros(n)), "torque": (G0, GN)}
        self.scale = {}  # unit of F per quantity: peak^2
        for kind, I, X in zip(_KINDS, integrals, (qd_nodes, tau_nodes)):
            rms = getattr(limits, f"{kind}_rms")
            if rms:
                scale = self.scale[kind] = np.asarray(getattr(limits, f"{kind}_peak"), dtype=float) ** 2
                F = self.blocks[f"F_{kind}"] = ca.MX.sym(f"F_{kind}", n, self.C + 1)
                _cumulative(con, F, I / ca.repmat(ca.DM(scale), 1, self.C))
                r0, rN = (ca.DM(r / scale) for r in rest[kind])
                f_cells = _cell_nodes(X**2 / ca.repmat(ca.DM(scale), 1, X.shape[1]), self.C)
                _rms(con, F, f_cells, b, L, r0, rN, scale, rms, self.bands)
        g, self.lbg, self.ubg = con.vectors()

        self.lbx, self.ubx = self._variable_bounds(limits)
        x = ca.vertcat(*[ca.vec(v) for v in self.blocks.values()])
        self.solver = ca.nlpsol("totgc_ipopt", "ipopt", {"x": x, "f": ca.sum1(Dt), "g": g}, ipopt_options)
        self.build_time = time.perf_counter() - start

    def boundaries(self, durations) -> np.ndarray:
        """Cell boundaries (C+1,) s at the given segment durations."""
        L = np.repeat(self.S @ durations / 2.0, 2)
        return np.concatenate([[0.0], np.cumsum(L)])

    def bands_hold(self, durations) -> bool:
        """Whether every window edge lies inside its band at these durations (always, with all cells)."""
        b = self.boundaries(durations)
        return all(_bands_hold(b, w, starts, width) for w, (starts, width) in self.bands.items())

    def _variable_bounds(self, limits):
        """lbx, ubx: waypoints, start and end at rest, velocity and acceleration peaks, F_0 = 0."""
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
        }
        for kind in self.scale:  # F >= 0 follows from its definition: no bound (it would be degenerate)
            F_lo, F_hi = np.full((n, C + 1), -np.inf), np.full((n, C + 1), np.inf)
            F_lo[:, 0] = F_hi[:, 0] = 0.0
            bounds[f"F_{kind}"] = (F_lo, F_hi)
        lo, hi = zip(*(bounds[name] for name in self.blocks))
        return np.concatenate([x.ravel(order="F") for x in lo]), np.concatenate([x.ravel(order="F") for x in hi])

    def pack(self, durations, u):
        """x from durations (N,) and u (M, n): knot states rolled out, F integrated at them."""
        h = self.S @ durations
        q, qd = rollout(self.W[0], h, u)
        values = {"Delta_t": durations, "u": u.T, "q": q.T, "qd": qd.T}
        integrals = self.interval(q.T[:, :-1], qd.T[:, :-1], u.T, h[None, :])[3:]
        for kind, I in zip(_KINDS, integrals):
            if kind in self.scale:
                values[f"F_{kind}"] = np.cumsum(np.hstack([np.zeros((self.n, 1)), np.asarray(I)]), axis=1) / self.scale[kind][:, None]
        return np.concatenate([np.ravel(values[name], order="F") for name in self.blocks])

    def unpack(self, x):
        """durations (N,) and u (M, n) from x."""
        x = np.asarray(x).ravel()
        return x[: self.N], x[self.N : self.N + self.M * self.n].reshape(self.M, self.n)

    def solve(self, durations, u, previous=None):
        """Run IPOPT from (durations, u), or from ``previous``, the solution of an NLP with the same layout.

        Returns durations, u, IPOPT's stats and the solution (x and multipliers).
        """
        start = {"x0": self.pack(durations, u)}
        if previous is not None:
            start = {"x0": previous["x"], "lam_x0": previous["lam_x"], "lam_g0": previous["lam_g"]}
        sol = self.solver(**start, lbx=self.lbx, ubx=self.ubx, lbg=self.lbg, ubg=self.ubg)
        return (*self.unpack(sol["x"]), self.solver.stats(), sol)


def default_ipopt_options(max_iter: int = 3000, tol: float = 1e-8, print_level: int = 0) -> dict:
    """casadi.nlpsol options; IPOPT's own under "ipopt"."""
    return {
        "ipopt": {"max_iter": max_iter, "tol": tol, "print_level": print_level, "mu_strategy": "adaptive", "sb": "yes"},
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
    window_band: Optional[int] = WINDOW_BAND,
    ipopt_options: Optional[dict] = None,
) -> IpoptResult:
    """Time-optimal trajectory through the waypoints W (N+1, n) under ``limits``, by IPOPT.

    warm_start: first solve the peak-only problem (paper eq. 16) on M'_i =
    :func:`warm_start_intervals` intervals per segment from :func:`initial_guess`,
    then start the full problem from its durations and its accelerations repeated
    M_i / M'_i times (the same motion). Without it, or if the warm start fails, the
    full problem starts from :func:`initial_guess`.
    window_band: half-width in cells of the window bands (module docstring); None:
    every window sums over all cells. ipopt_options: IPOPT options (name -> value)
    overriding :func:`default_ipopt_options` in every solve.
    """
    start = time.perf_counter()
    W = np.asarray(W, dtype=float)
    if W.ndim != 2 or W.shape[0] < 2 or W.shape[1] != robot.n:
        raise ValueError(f"W must have shape (N+1, {robot.n}) with N >= 1, got {W.shape}")
    Ms = segment_intervals(intervals_per_segment, W.shape[0] - 1)
    options = default_ipopt_options(max_iter, tol, print_level)
    options["ipopt"].update(ipopt_options or {})
    restart_options = {**options, "ipopt": {**options["ipopt"], **RESTART_OPTIONS}}

    warm_time, warm_iterations = 0.0, 0
    durations, u = initial_guess(W, Ms, limits)
    if warm_start:
        Mw = warm_start_intervals(Ms)
        coarse = _NLP(robot, limits.peak_only(), W, Mw, options, window_band, None)
        dw, uw, stats, _ = coarse.solve(*initial_guess(W, Mw, limits))
        warm_iterations = int(stats["iter_count"])
        if stats["success"]:
            durations, u = dw, np.repeat(uw, np.repeat(Ms // Mw, Mw), axis=0)
        warm_time = time.perf_counter() - start

    build_time, iterations, previous = 0.0, 0, None
    for rounds in range(1, MAX_BAND_ROUNDS + 1):  # re-centre the window bands until every edge stays inside
        nlp = _NLP(robot, limits, W, Ms, options if previous is None else restart_options, window_band, durations)
        durations, u, stats, previous = nlp.solve(durations, u, previous)
        build_time, iterations = build_time + nlp.build_time, iterations + int(stats["iter_count"])
        settled = nlp.bands_hold(durations)
        if settled:
            break
    trajectory = Trajectory.from_motion(robot, W[0], nlp.S @ durations, u, nlp.waypoint_index)
    return IpoptResult(
        T=float(np.sum(durations)),
        durations=durations,
        qdd=u,
        trajectory=trajectory,
        success=bool(stats["success"]) and settled,
        ipopt_status=str(stats["return_status"]) if settled else "Window_Bands_Not_Settled",
        iterations=iterations,
        wall_time=time.perf_counter() - start,
        build_time=build_time,
        warm_start_time=warm_time,
        warm_start_iterations=warm_iterations,
        rounds=rounds,
    )
