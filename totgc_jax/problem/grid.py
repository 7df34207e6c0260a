"""The time grid: segment durations -> intervals, the double-integrator rollout and
the projection of accelerations onto the waypoint / rest equalities.

A path of N segments has ``M_i`` equal intervals in segment i (``Grid``). Within
a segment every interval has length ``h_i = Delta_t_i / M_i``. The accelerations
of segment i must bring the state from ``(W_{i-1}, V_{i-1})`` to ``(W_i, V_i)``:

    sum_k u_k h_i                               = V_i - V_{i-1}
    sum_k u_k h_i^2 (M_i - k - 1/2)             = W_i - W_{i-1} - V_{i-1} Delta_t_i

Divided by ``h_i`` and ``h_i^2`` these rows no longer depend on the durations, so
the orthogonal projection onto them is a constant 2x2 solve per segment. With the
waypoint velocities V (V_0 = V_N = 0) as free variables, every segment is
projected independently: all segments at once, no loop over knots.
"""
from __future__ import annotations

import dataclasses
from typing import Sequence, Union

import numpy as np
import jax.numpy as jnp

#: node fractions of an interval: two cells of a 5-point (Boole) rule
NODE_FRACTIONS = np.linspace(0.0, 1.0, 9)


@dataclasses.dataclass(frozen=True)
class Grid:
    """Static interval structure of a path: ``intervals`` holds M_i for each segment (>= 2)."""

    intervals: tuple

    @staticmethod
    def make(intervals_per_segment: Union[int, Sequence[int]], n_segments: int) -> "Grid":
        if np.ndim(intervals_per_segment) == 0:
            intervals = (int(intervals_per_segment),) * n_segments
        else:
            intervals = tuple(int(m) for m in intervals_per_segment)
        if len(intervals) != n_segments:
            raise ValueError(f"intervals_per_segment has {len(intervals)} entries for {n_segments} segments")
        if min(intervals) < 2:
            raise ValueError("intervals_per_segment must be >= 2 (one interval cannot meet both the waypoint and its velocity)")
        return Grid(intervals)

    @property
    def N(self) -> int:
        return len(self.intervals)

    @property
    def M(self) -> int:
        return int(sum(self.intervals))

    @property
    def segment(self) -> np.ndarray:
        """(M,) segment index of every interval."""
        return np.repeat(np.arange(self.N), self.intervals)

    @property
    def local(self) -> np.ndarray:
        """(M,) index of every interval inside its segment."""
        return np.concatenate([np.arange(m) for m in self.intervals])

    @property
    def waypoint_index(self) -> np.ndarray:
        """(N+1,) knot index of each waypoint."""
        return np.concatenate([[0], np.cumsum(self.intervals)])

    def coarsen(self, factor: int) -> "Grid":
        """Grid with M_i / factor intervals per segment (factor must divide every M_i)."""
        return Grid(tuple(m // factor for m in self.intervals))

    def warm_start_factor(self) -> int:
        """Largest common divisor f of the M_i with M_i / f >= 2 and f <= 5 (1: no coarser grid)."""
        g = int(np.gcd.reduce(np.array(self.intervals)))
        return max([f for f in range(1, 6) if g % f == 0 and min(self.intervals) // f >= 2])


def interval_lengths(grid: Grid, durations):
    """(M,) interval lengths h_k (s) from segment durations (N,) (s)."""
    return durations[grid.segment] / jnp.asarray(grid.intervals, durations.dtype)[grid.segment]


def _projection_rows(grid: Grid, dtype):
    """Dimensionless constraint rows a1 = 1, a2 = M_i - k - 1/2 (M,) and the inverse Gram (N, 2, 2)."""
    m = np.asarray(grid.intervals, float)
    a2 = m[grid.segment] - grid.local - 0.5
    s2 = np.array([np.sum(a2[grid.segment == i]) for i in range(grid.N)])
    s22 = np.array([np.sum(a2[grid.segment == i] ** 2) for i in range(grid.N)])
    gram = np.stack([np.stack([m, s2], -1), np.stack([s2, s22], -1)], -2)
    return jnp.asarray(a2, dtype), jnp.asarray(np.linalg.inv(gram), dtype)


def project_accelerations(grid: Grid, W, V, durations, u):
    """Closest accelerations to ``u`` (M, n) that pass the waypoints W (N+1, n) with velocities V (N+1, n).

    V[0] and V[N] are the start and end velocities (0 for a rest-to-rest path).
    """
    dtype = u.dtype
    a2, gram_inv = _projection_rows(grid, dtype)
    seg = grid.segment
    h = durations / jnp.asarray(grid.intervals, dtype)  # (N,)
    b1 = (V[1:] - V[:-1]) / h[:, None]  # (N, n)
    b2 = (W[1:] - W[:-1] - V[:-1] * durations[:, None]) / (h**2)[:, None]
    r1 = jnp.zeros_like(b1).at[seg].add(u) - b1
    r2 = jnp.zeros_like(b2).at[seg].add(u * a2[:, None]) - b2
    lam = jnp.einsum("sij,jsn->isn", gram_inv, jnp.stack([r1, r2]))  # (2, N, n)
    return u - lam[0][seg] - lam[1][seg] * a2[:, None]


def rollout(q0, h, u):
    """Knot positions and velocities (M+1, n) of the double integrator from rest at q0."""
    dq = jnp.cumsum(u * h[:, None], axis=0)
    qd = jnp.concatenate([jnp.zeros_like(q0)[None], dq], axis=0)
    step = qd[:-1] * h[:, None] + 0.5 * u * (h**2)[:, None]
    q = q0[None] + jnp.concatenate([jnp.zeros_like(q0)[None], jnp.cumsum(step, axis=0)], axis=0)
    return q, qd


def vertex_positions(q, qd, h):
    """Position (M, n) at the vertex of each interval's parabola where the velocity changes sign
    inside the interval (the extreme position between nodes), else at the interval's start.
    From knots q, qd (M+1, n) and interval lengths h (M,): q0 + (h/2) v0^2 / (v0 - v1)."""
    v0, v1 = qd[:-1], qd[1:]
    inside = v0 * v1 < 0
    return q[:-1] + jnp.where(inside, 0.5 * h[:, None] * v0**2 / jnp.where(inside, v0 - v1, 1.0), 0.0)


def node_states(q, qd, h, u):
    """Positions and velocities (M, 9, n) at the nodes NODE_FRACTIONS of every interval."""
    s = jnp.asarray(NODE_FRACTIONS, h.dtype)[None, :, None] * h[:, None, None]  # (M, 9, 1)
    qn = q[:-1, None] + qd[:-1, None] * s + 0.5 * u[:, None] * s**2
    qdn = qd[:-1, None] + u[:, None] * s
    return qn, qdn
