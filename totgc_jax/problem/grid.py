"""The time grid: segment durations -> intervals, the double-integrator rollout and
the projection of accelerations onto the waypoint / rest equalities.

A path of N segments has ``m`` equal intervals in every segment (``Grid``). Within
segment i every interval has length ``h_i = Delta_t_i / m``. The accelerations
of segment i must bring the state from ``(W_{i-1}, V_{i-1})`` to ``(W_i, V_i)``:

    sum_k u_k h_i                               = V_i - V_{i-1}
    sum_k u_k h_i^2 (M_i - k - 1/2)             = W_i - W_{i-1} - V_{i-1} Delta_t_i

Divided by ``h_i`` and ``h_i^2`` these rows no longer depend on the durations, so
the orthogonal projection onto them is a constant 2x2 solve per segment. With the
waypoint velocities V (V_0 = V_N = 0) as free variables, every segment is
projected and rolled out independently of the others (``segment_starts``, vmapped over
the segments): the node states of a segment depend only on its own duration, its
two waypoint velocities and its own accelerations.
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
    """Static interval structure of a path: ``intervals`` holds the intervals of each segment (equal, >= 2)."""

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
        if len(set(intervals)) > 1:
            raise ValueError(f"intervals_per_segment must be the same for every segment, got {intervals}")
        return Grid(intervals)

    @property
    def N(self) -> int:
        return len(self.intervals)

    @property
    def m(self) -> int:
        """Intervals per segment."""
        return self.intervals[0]

    @property
    def M(self) -> int:
        return int(sum(self.intervals))

    @property
    def segment(self) -> np.ndarray:
        """(M,) segment index of every interval."""
        return np.repeat(np.arange(self.N), self.intervals)

    @property
    def waypoint_index(self) -> np.ndarray:
        """(N+1,) knot index of each waypoint."""
        return np.concatenate([[0], np.cumsum(self.intervals)])


def _projection_rows(m: int, dtype, xp=jnp):
    """Dimensionless rows a2 = m - k - 1/2 (m,) of a segment of m intervals, and the inverse Gram (2, 2)."""
    a2 = m - np.arange(m) - 0.5
    gram = np.array([[m, a2.sum()], [a2.sum(), (a2**2).sum()]])
    return xp.asarray(a2, dtype), xp.asarray(np.linalg.inv(gram), dtype)


def segment_starts(Wa, Wb, Va, Vb, duration, u, xp=jnp):
    """One segment: the accelerations closest to ``u`` (m, n) that bring the state from (Wa, Va) to
    (Wb, Vb) (n,) in ``duration`` (s), and the position and velocity (m, n) at the start of each of its
    m intervals. Returns (q_start, qd_start, u_projected). xp: the array module (jax.numpy, or numpy)."""
    m, dtype = u.shape[0], u.dtype
    a2, gram_inv = _projection_rows(m, dtype, xp)
    h = duration / m
    r1 = xp.sum(u, axis=0) - (Vb - Va) / h
    r2 = xp.sum(u * a2[:, None], axis=0) - (Wb - Wa - Va * duration) / h**2
    lam = gram_inv @ xp.stack([r1, r2])  # (2, n)
    u = u - lam[0] - lam[1] * a2[:, None]
    qd = Va + xp.concatenate([xp.zeros_like(Va)[None], xp.cumsum(u[:-1] * h, axis=0)])
    step = qd[:-1] * h + 0.5 * u[:-1] * h**2
    q = Wa + xp.concatenate([xp.zeros_like(Wa)[None], xp.cumsum(step, axis=0)])
    return q, qd, u


def interval_nodes(q0, qd0, u, h):
    """Positions and velocities (..., 9, n) at the nodes NODE_FRACTIONS of intervals of length h (s)
    that start at q0, qd0 (..., n) with constant acceleration u (..., n)."""
    s = jnp.asarray(NODE_FRACTIONS, u.dtype)[:, None] * h  # (9, 1)
    q0, qd0, u = q0[..., None, :], qd0[..., None, :], u[..., None, :]
    return q0 + qd0 * s + 0.5 * u * s**2, qd0 + u * s


def vertex_positions(q0, qd0, u, h):
    """Position (M, n) at the vertex of each interval's parabola where the velocity changes sign
    inside the interval (the extreme position between nodes), else at the interval's start.
    From the state q0, qd0 (M, n) at each interval's start, its acceleration u (M, n) and length h (M,):
    q0 + (h/2) v0^2 / (v0 - v1), v1 = v0 + u h the velocity at its end."""
    v1 = qd0 + u * h[:, None]
    inside = qd0 * v1 < 0
    return q0 + jnp.where(inside, 0.5 * h[:, None] * qd0**2 / jnp.where(inside, qd0 - v1, 1.0), 0.0)
