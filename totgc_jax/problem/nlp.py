"""The time-optimal NLP of one path as pure functions of a flat decision vector.

Decision vector x = [s (N,), y ((N-1) n,), z (M n,)]:
- segment durations ``Delta_t = d_min + d0 * exp(s)`` (s): positive by construction,
  d0 the initial guess, ``d_min`` = 1 ms so a repeated waypoint (a stop) stays finite;
- interior waypoint velocities ``V = v_peak * y`` (rad/s), V_0 = V_N = 0;
- raw accelerations ``v = a_peak * z`` (rad/s^2), projected per segment onto the
  waypoint equalities (grid.segment_starts), so the waypoints are hit and
  the path ends at rest by construction.
The objective is T / sum(d0); the constraints are those of problem.constraints.

Segment i reads only its own variables ``xi_i = [s_i, y_i, y_{i+1}, z_i]`` (``segment_variables``;
y_0 = y_N = 0): its node states are a function of xi_i alone, which the structured Hessian of
problem.hessian exploits.
"""
from __future__ import annotations

import dataclasses
from typing import NamedTuple

import numpy as np
import jax
import jax.numpy as jnp

from ..robot import payload as _payload
from ..robot.dynamics import point_velocity
from . import constraints as C
from .grid import Grid, interval_nodes, segment_starts, vertex_positions

#: shortest segment duration (s)
MIN_DURATION = 1e-3


@dataclasses.dataclass(frozen=True)
class Layout:
    """Static sizes of the decision vector for ``grid`` and ``n`` joints."""

    grid: Grid
    n: int

    @property
    def size(self) -> int:
        return self.grid.N + (self.grid.N - 1) * self.n + self.grid.M * self.n

    @property
    def segment_size(self) -> int:
        """Length of one segment's variables xi_i: 1 + 2 n + m n."""
        return 1 + 2 * self.n + self.grid.m * self.n

    def segment_index(self) -> np.ndarray:
        """(N, segment_size) index of every segment's variables in x extended by one zero entry at
        index ``size`` (the fixed rest velocities V_0 = V_N = 0)."""
        g, n = self.grid, self.n
        y0 = g.N
        z0 = g.N + (g.N - 1) * n
        rest = np.full(n, self.size)

        def velocity(k):  # waypoint k's velocity entries
            return rest if k in (0, g.N) else y0 + (k - 1) * n + np.arange(n)

        return np.stack([np.concatenate([[i], velocity(i), velocity(i + 1), z0 + i * g.m * n + np.arange(g.m * n)])
                         for i in range(g.N)])


class States(NamedTuple):
    """The motion at the solver's nodes, every interval of every segment in order."""

    q: jax.Array  # (M, 9, n) positions at the nodes (rad)
    qd: jax.Array  # (M, 9, n) velocities at the nodes (rad/s)
    u: jax.Array  # (M, n) accelerations (rad/s^2)
    h: jax.Array  # (M,) interval lengths (s)
    durations: jax.Array  # (N,) segment durations (s)


def segment_variables(layout: Layout, x, xp=jnp):
    """(N, segment_size) variables of every segment (see Layout.segment_index)."""
    return xp.append(x, xp.zeros(1, x.dtype))[layout.segment_index()]


def segment_start_states(layout: Layout, xi, Wa, Wb, d0, limits, xp=jnp):
    """One segment's positions and velocities at the start of each interval and its accelerations
    (m, n), and its duration, from its variables xi (segment_size,), waypoints Wa, Wb (n,) and
    initial duration d0. xp: the array module (jax.numpy, or numpy)."""
    n, m = layout.n, layout.grid.m
    dt = xi.dtype
    vp, ap = xp.asarray(limits.velocity_peak, dt), xp.asarray(limits.acceleration_peak, dt)
    duration = MIN_DURATION + d0 * xp.exp(xi[0])
    q, qd, u = segment_starts(Wa, Wb, vp * xi[1:1 + n], vp * xi[1 + n:1 + 2 * n], duration,
                              ap * xi[1 + 2 * n:].reshape(m, n), xp)
    return q, qd, u, duration


def segment_states(layout: Layout, xi, Wa, Wb, d0, limits):
    """One segment's node positions, velocities (m, 9, n), accelerations (m, n) and duration
    (``segment_start_states`` expanded to the nodes by grid.interval_nodes)."""
    q, qd, u, duration = segment_start_states(layout, xi, Wa, Wb, d0, limits)
    qn, qdn = interval_nodes(q, qd, u, duration / layout.grid.m)
    return qn, qdn, u, duration


def states(layout: Layout, x, W, d0, limits) -> States:
    """The node states of decision vector x for waypoints W (N+1, n) and initial durations d0 (N,)."""
    g = layout.grid
    one = lambda xi, Wa, Wb, d: segment_states(layout, xi, Wa, Wb, d, limits)
    qn, qdn, u, durations = jax.vmap(one)(segment_variables(layout, x), W[:-1], W[1:], d0)
    flat = lambda a: a.reshape((g.M,) + a.shape[2:])
    h = jnp.repeat(durations / g.m, g.m)
    return States(flat(qn), flat(qdn), flat(u), h, durations)


def decode(layout: Layout, x, W, d0, limits, xp=jnp):
    """Durations (N,), waypoint velocities (N+1, n) and projected accelerations (M, n). With xp numpy,
    in NumPy (nothing compiled: the planner's float64 rebuild)."""
    g, n = layout.grid, layout.n
    dt = x.dtype
    one = lambda xi, Wa, Wb, d: segment_start_states(layout, xi, Wa, Wb, d, limits, xp)[2:]
    args = (segment_variables(layout, x, xp), W[:-1], W[1:], d0)
    if xp is jnp:
        u, durations = jax.vmap(one)(*args)
    else:
        u, durations = (np.stack(a) for a in zip(*[one(*a) for a in zip(*args)]))
    zero = xp.zeros((1, n), dt)
    y = x[g.N:g.N + (g.N - 1) * n].reshape(g.N - 1, n)
    V = xp.concatenate([zero, y * xp.asarray(limits.velocity_peak, dt), zero])
    return durations, V, u.reshape(g.M, n)


def encode(layout: Layout, durations, V, u, d0, limits):
    """Inverse of :func:`decode` (u is taken as the raw accelerations)."""
    dt = u.dtype
    s = jnp.log(jnp.maximum(durations - MIN_DURATION, 1e-9) / d0)
    y = (V[1:-1] / jnp.asarray(limits.velocity_peak, dt)).ravel()
    z = (u / jnp.asarray(limits.acceleration_peak, dt)).ravel()
    return jnp.concatenate([s, y, z])


def knots(st: States):
    """Knot positions and velocities (M+1, n) of node states."""
    return (jnp.concatenate([st.q[:, 0], st.q[-1:, 8]]), jnp.concatenate([st.qd[:, 0], st.qd[-1:, 8]]))


def motion(layout: Layout, x, W, d0, limits):
    """Interval lengths h (M,), accelerations u (M, n), knot q, qd (M+1, n)."""
    st = states(layout, x, W, d0, limits)
    q, qd = knots(st)
    return st.h, st.u, q, qd


def objective_of_durations(durations, d0):
    """Total time relative to the initial guess, T / sum(d0)."""
    return jnp.sum(durations) / jnp.sum(d0)


def objective(layout: Layout, x, W, d0, limits):
    """Total time relative to the initial guess, T / sum(d0)."""
    return objective_of_durations(MIN_DURATION + d0 * jnp.exp(x[:layout.grid.N]), d0)


def node_torques(robot, st: States):
    """Inverse dynamics at every node (M, 9, n), N m; ``robot`` a Robot, or a LoadedRobot whose
    segment i's payload loads the nodes of segment i (robot.payload.torques)."""
    return _payload.torques(robot, st.q, st.qd, jnp.broadcast_to(st.u[:, None], st.q.shape))


def tool_speed_values(robot, st: States, limits):
    """Tool-speed rows |v|^2 / v_peak^2 - 1 at every node (M, 9) (smooth at v = 0), v the velocity of
    the limit's point, v_peak its segment's peak; empty without a tool-speed limit."""
    ts = limits.tool_speed
    if ts is None:
        return jnp.zeros((0,), st.q.dtype)
    base = _payload.base_robot(robot)
    dt = st.q.dtype
    v = point_velocity(base, st.q, st.qd, ts.frame_name(base), jnp.asarray(ts.point, dt))
    N = st.durations.shape[0]
    peak = jnp.repeat(ts.segment_peaks(N, jnp, dt), st.q.shape[0] // N)  # (M,)
    return (jnp.sum(v**2, axis=-1) / peak[:, None] ** 2 - 1.0).ravel()


def peak_values(st: States, tau, limits, robot):
    """The peak constraints (flat): node-local, each row reads one node (velocity, acceleration and
    parabola vertex from the first node of an interval; the last knot's velocity from the last node;
    the tool speed, last, from q and qd at a node)."""
    _, qd_knots = knots(st)
    vertex = vertex_positions(st.q[:, 0], st.qd[:, 0], st.u, st.h)
    rows = C.peak_constraints(limits, st.q, vertex, qd_knots, st.u, tau)
    if limits.tool_speed is None:
        return rows
    return jnp.concatenate([rows, tool_speed_values(robot, st, limits)])


def has_rms(limits) -> bool:
    return bool(limits.velocity_rms or limits.torque_rms)


def rms_values(st: States, qd2, tau2, rest, limits, temperature):
    """The RMS constraints (flat) from the squared node velocities and torques (M, 9, n) and the
    rest torques (2, n) at the start and end pose."""
    return C.rms_constraints(limits, st.h, qd2, tau2, rest[0], rest[1], temperature)


def rest_torques(robot, W):
    """Gravity torque (2, n) at the start and end pose (holding the first and the last segment's payload)."""
    return _payload.rest_gravity(robot, W)


def constraints_of_states(st: States, W, robot, limits, temperature, rms_weight=1.0):
    """All inequality constraints g <= 0 (flat), scaled by their limits: the peaks, then the RMS rows
    (times ``rms_weight``: 0 switches them off without changing the shapes)."""
    tau = node_torques(robot, st)
    g = [peak_values(st, tau, limits, robot)]
    if has_rms(limits):
        g.append(rms_weight * rms_values(st, st.qd**2, tau**2, rest_torques(robot, W), limits, temperature))
    return jnp.concatenate(g)


def constraint_values(layout: Layout, x, W, d0, robot, limits, temperature, rms_weight=1.0):
    """All inequality constraints g(x) <= 0 (flat), scaled by their limits (``constraints_of_states``)."""
    return constraints_of_states(states(layout, x, W, d0, limits), W, robot, limits, temperature, rms_weight)


def initial_durations(W, limits, factor: float = 1.5):
    """Segment durations (N,) from a rest-to-rest bang-bang bound of the slowest joint, times ``factor``.

    Per joint with distance d, peak velocity v, acceleration a: 2 sqrt(d/a) if the
    velocity peak is not reached, else d/v + v/a.
    """
    dt = W.dtype
    d = jnp.abs(jnp.diff(W, axis=0))
    v, a = jnp.asarray(limits.velocity_peak, dt), jnp.asarray(limits.acceleration_peak, dt)
    t = jnp.where(d < v**2 / a, 2.0 * jnp.sqrt(d / a), d / v + v / a)
    return factor * jnp.maximum(jnp.max(t, axis=1), 0.05)
