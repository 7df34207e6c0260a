"""Inner minimiser: damped Newton with a backtracking (Armijo) line search.

Each iteration takes the value, gradient and (generalised) Hessian of the function at the
current point from ``derivatives``, factors ``H + delta I`` by Cholesky (delta raised tenfold
until the factor exists: the shift makes an indefinite model convex; the Hessian is a
solver/linear.py Hessian, dense or of blocks), and backtracks along the
Newton direction with value-only evaluations (``value``). The shift falls after a full step and
rises after a shortened one, as in Levenberg-Marquardt, so that far from a minimum the step
turns towards the gradient and near one it is the Newton step.
"""
from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp

ARMIJO = 1e-4
#: range of the Hessian shift delta
MIN_SHIFT, MAX_SHIFT = 1e-10, 1e10
#: backtracking halvings before a step is given up
MAX_BACKTRACKS = 30


class NewtonResult(NamedTuple):
    x: jax.Array
    value: jax.Array
    aux: jax.Array  # the value function's auxiliary output at x
    grad_norm: jax.Array  # max |gradient| at the last point where the derivatives were taken
    iterations: jax.Array  # Newton steps (derivative evaluations)
    evaluations: jax.Array  # value evaluations of the line searches
    shift: jax.Array  # the Hessian shift at the end, to warm-start a related minimisation


def _shifted_solve(H, g, shift):
    """(delta, (H + delta I)^-1 g) with the smallest delta >= shift (tenfold steps) for which H + delta I
    has a Cholesky factor (H: a solver/linear.py Hessian)."""

    def fails(c):
        return ~c[3] | (~c[2] & (c[0] < MAX_SHIFT))

    def raise_shift(c):  # the first pass solves at shift itself: H.solve is traced once
        d = jnp.where(c[3], jnp.maximum(10.0 * c[0], 1e-8), c[0])
        return (d, *H.solve(d, g), jnp.asarray(True))

    no = jnp.asarray(False)
    d, x, _, _ = jax.lax.while_loop(fails, raise_shift, (shift, jnp.zeros_like(g), no, no))
    return d, x


def newton_minimize(value: Callable, derivatives: Callable, x0, max_iterations, gtol, shift0) -> NewtonResult:
    """Minimise a function from x0 with at most ``max_iterations`` Newton steps.

    value(x) -> (f, aux); derivatives(x) -> (f, gradient, Hessian, aux), the Hessian a solver/linear.py
    Hessian (``solve(shift, b)``). Stops when max |gradient| <= gtol.
    ``max_iterations`` and ``gtol`` may be traced (the peak-only stage and the full problem share one program).
    """
    dt = x0.dtype
    # f and aux at x come from derivatives(x) in the first step (0 steps return f = inf and zero aux)
    aux0 = jax.tree_util.tree_map(lambda a: jnp.zeros(a.shape, a.dtype), jax.eval_shape(value, x0)[1])
    init = dict(x=x0, f=jnp.asarray(jnp.inf, dt), aux=aux0, gnorm=jnp.asarray(jnp.inf, dt),
                shift=jnp.asarray(shift0, dt), it=jnp.asarray(0), evals=jnp.asarray(0), stalled=jnp.asarray(False))

    def keep_going(st):
        return (st["it"] < max_iterations) & (st["gnorm"] > gtol) & ~st["stalled"]

    def step(st):
        x = st["x"]
        f, g, H, aux = derivatives(x)
        gnorm = jnp.max(jnp.abs(g))
        shift, d = _shifted_solve(H, -g, st["shift"])
        slope = jnp.dot(g, d)

        def backtrack(ls):
            return ~ls["ok"] & (ls["k"] < MAX_BACKTRACKS)

        def trial(ls):
            alpha = ls["alpha"] * jnp.where(ls["k"] > 0, 0.5, 1.0)
            f_t, aux_t = value(x + alpha * d)
            ok = jnp.isfinite(f_t) & (f_t <= f + ARMIJO * alpha * slope)
            return dict(alpha=alpha, f=f_t, aux=aux_t, ok=ok, k=ls["k"] + 1)

        converged = gnorm <= gtol
        ls = jax.lax.while_loop(backtrack, trial, dict(alpha=jnp.asarray(1.0, dt), f=f, aux=aux,
                                                       ok=converged, k=jnp.asarray(0)))
        take = ls["ok"] & ~converged
        full = ls["ok"] & (ls["k"] == 1)
        new_shift = jnp.clip(jnp.where(full, shift / 4.0, jnp.maximum(shift, 1e-8) * 4.0), MIN_SHIFT, MAX_SHIFT)
        return dict(x=jnp.where(take, x + ls["alpha"] * d, x), f=jnp.where(take, ls["f"], f),
                    aux=jax.tree_util.tree_map(lambda a, b: jnp.where(take, a, b), ls["aux"], aux),
                    gnorm=gnorm, shift=new_shift.astype(dt), it=st["it"] + 1, evals=st["evals"] + ls["k"],
                    stalled=~ls["ok"] & ~converged)

    st = jax.lax.while_loop(keep_going, step, init)
    return NewtonResult(st["x"], st["f"], st["aux"], st["gnorm"], st["it"], st["evals"], st["shift"])
