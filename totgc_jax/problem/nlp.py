"""The time-optimal NLP of one path as pure functions of a flat decision vector.

Decision vector x = [s (N,), y ((N-1) n,), z (M n,)]:
- segment durations ``Delta_t = d_min + d0 * exp(s)`` (s): positive by construction,
  d0 the initial guess, ``d_min`` = 1 ms so a repeated waypoint (a stop) stays finite;
- interior waypoint velocities ``V = v_peak * y`` (rad/s), V_0 = V_N = 0;
- raw accelerations ``v = a_peak * z`` (rad/s^2), projected per segment onto the
  waypoint equalities (grid.project_accelerations), so the waypoints are hit and
  the path ends at rest by construction.
The objective is T / sum(d0); the constraints are those of problem.constraints.
"""
from __future__ import annotations

import dataclasses

import jax.numpy as jnp

from ..robot.dynamics import gravity, inverse_dynamics
from . import constraints as C
from .grid import Grid, interval_lengths, node_states, project_accelerations, rollout, vertex_positions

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


def decode(layout: Layout, x, W, d0, limits):
    """Durations (N,), waypoint velocities (N+1, n) and projected accelerations (M, n)."""
    g, n = layout.grid, layout.n
    dt = x.dtype
    s, y, z = jnp.split(x, [g.N, g.N + (g.N - 1) * n])
    durations = MIN_DURATION + d0 * jnp.exp(s)
    zero = jnp.zeros((1, n), dt)
    V = jnp.concatenate([zero, y.reshape(g.N - 1, n) * jnp.asarray(limits.velocity_peak, dt), zero])
    u = project_accelerations(g, W, V, durations, z.reshape(g.M, n) * jnp.asarray(limits.acceleration_peak, dt))
    return durations, V, u


def encode(layout: Layout, durations, V, u, d0, limits):
    """Inverse of :func:`decode` (u is taken as the raw accelerations)."""
    dt = u.dtype
    s = jnp.log(jnp.maximum(durations - MIN_DURATION, 1e-9) / d0)
    y = (V[1:-1] / jnp.asarray(limits.velocity_peak, dt)).ravel()
    z = (u / jnp.asarray(limits.acceleration_peak, dt)).ravel()
    return jnp.concatenate([s, y, z])


def motion(layout: Layout, x, W, d0, limits):
    """Interval lengths h (M,), accelerations u (M, n), knot q, qd (M+1, n)."""
    durations, _, u = decode(layout, x, W, d0, limits)
    h = interval_lengths(layout.grid, durations)
    q, qd = rollout(W[0], h, u)
    return h, u, q, qd


def objective(layout: Layout, x, W, d0, limits):
    """Total time relative to the initial guess, T / sum(d0)."""
    durations, _, _ = decode(layout, x, W, d0, limits)
    return jnp.sum(durations) / jnp.sum(d0)


def constraint_values(layout: Layout, x, W, d0, robot, limits, temperature):
    """All inequality constraints g(x) <= 0 (flat), scaled by their limits."""
    h, u, q, qd = motion(layout, x, W, d0, limits)
    qn, qdn = node_states(q, qd, h, u)
    tau = inverse_dynamics(robot, qn, qdn, jnp.broadcast_to(u[:, None], qn.shape))
    g = [C.peak_constraints(limits, qn, vertex_positions(q, qd, h), qd, u, tau)]
    if limits.velocity_rms or limits.torque_rms:
        rest = gravity(robot, jnp.stack([W[0], W[-1]]))
        g.append(C.rms_constraints(limits, h, qdn, tau, rest[0], rest[1], temperature))
    return jnp.concatenate(g)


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
