"""Inner minimiser: L-BFGS with a backtracking (Armijo) line search, one evaluation per step.

Written as a single ``lax.while_loop`` whose body evaluates the function and its
gradient at exactly one trial point: the compiled program holds one copy of the
function (small compile times, nothing nested under ``vmap``). A rejected trial
shrinks the step by a safeguarded quadratic interpolation; an accepted one
updates the curvature memory and computes the next direction by the two-loop
recursion.
"""
from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp

ARMIJO = 1e-4


class Memory(NamedTuple):
    """L-BFGS curvature pairs: rows of S (steps) and Y (gradient changes), newest at head - 1."""

    S: jax.Array  # (m, size)
    Y: jax.Array  # (m, size)
    rho: jax.Array  # (m,) 1 / (s . y)
    count: jax.Array  # valid pairs
    head: jax.Array

    @staticmethod
    def empty(size: int, dtype, m: int = 10) -> "Memory":
        return Memory(jnp.zeros((m, size), dtype), jnp.zeros((m, size), dtype), jnp.zeros(m, dtype),
                      jnp.asarray(0), jnp.asarray(0))


class InnerResult(NamedTuple):
    x: jax.Array
    value: jax.Array
    aux: jax.Array  # the function's auxiliary output at x
    grad_norm: jax.Array
    evaluations: jax.Array
    memory: Memory  # curvature pairs at the end, to warm-start a related minimisation


def _two_loop(g, S, Y, rho, count, head):
    """-H g from the memory (S, Y rows, newest at head - 1, ``count`` valid pairs)."""
    m = S.shape[0]

    def back(i, carry):
        q, alphas = carry
        j = (head - 1 - i) % m
        a = jnp.where(i < count, rho[j] * jnp.dot(S[j], q), 0.0)
        return q - a * Y[j], alphas.at[j].set(a)

    q, alphas = jax.lax.fori_loop(0, m, back, (g, jnp.zeros(m, g.dtype)))
    newest = (head - 1) % m
    yy = jnp.dot(Y[newest], Y[newest])
    gamma = jnp.where(count > 0, jnp.dot(S[newest], Y[newest]) / jnp.where(yy > 0, yy, 1.0), 1.0)
    r = gamma * q

    def forward(i, r):
        j = (head - count + i) % m
        b = rho[j] * jnp.dot(Y[j], r)
        return jnp.where(i < count, r + S[j] * (alphas[j] - b), r)

    return -jax.lax.fori_loop(0, m, forward, r)


def lbfgs_minimize(fun: Callable, x0, max_evals, gtol: float, memory: Memory) -> InnerResult:
    """Minimise ``fun(x) -> (value, aux)`` from x0 with at most ``max_evals`` evaluations (may be traced).

    ``memory`` seeds the curvature pairs (``Memory.empty`` for a cold start; the
    previous result's memory when the function changed only a little, as between
    augmented-Lagrangian iterations).
    """
    dt = x0.dtype
    vg = jax.value_and_grad(fun, has_aux=True)
    m = memory.S.shape[0]
    # the first step is a zero step: it evaluates x0 at the loop's single call site
    aux0 = jax.tree_util.tree_map(lambda a: jnp.zeros(a.shape, a.dtype), jax.eval_shape(fun, x0)[1])
    init = dict(x=x0, f=jnp.asarray(jnp.inf, dt), aux=aux0, g=jnp.zeros_like(x0), d=jnp.zeros_like(x0),
                alpha=jnp.asarray(0.0, dt),
                S=memory.S, Y=memory.Y, rho=memory.rho, count=memory.count, head=memory.head,
                evals=jnp.asarray(0))

    def keep_going(st):
        first = st["evals"] == 0
        return first | ((st["evals"] < max_evals) & (jnp.linalg.norm(st["g"]) >= gtol) & (st["alpha"] > 1e-14))

    def step(st):
        gd = jnp.dot(st["g"], st["d"])
        x_t = st["x"] + st["alpha"] * st["d"]
        (f_t, aux_t), g_t = vg(x_t)
        first = st["evals"] == 0
        ok = first | (jnp.isfinite(f_t) & (f_t <= st["f"] + ARMIJO * st["alpha"] * gd))
        # accepted: update the memory and the direction
        s, y = x_t - st["x"], g_t - st["g"]
        sy = jnp.dot(s, y)
        push = ok & (sy > 1e-12 * jnp.linalg.norm(s) * jnp.linalg.norm(y))
        h = st["head"]
        S = jnp.where(push, st["S"].at[h].set(s), st["S"])
        Y = jnp.where(push, st["Y"].at[h].set(y), st["Y"])
        rho = jnp.where(push, st["rho"].at[h].set(1.0 / jnp.where(push, sy, 1.0)), st["rho"])
        head = jnp.where(push, (h + 1) % m, h)
        count = jnp.where(push, jnp.minimum(st["count"] + 1, m), st["count"])
        d_new = _two_loop(g_t, S, Y, rho, count, head)
        d_new = jnp.where(jnp.dot(d_new, g_t) < 0, d_new, -g_t)
        # rejected: shrink the step (quadratic interpolation, kept in [0.1, 0.5] of the step)
        a = st["alpha"]
        quad = -gd * a**2 / (2.0 * (jnp.where(jnp.isfinite(f_t), f_t, st["f"] + 1e30) - st["f"] - gd * a))
        a_shrunk = jnp.clip(quad, 0.1 * a, 0.5 * a)
        pick = lambda new, old: jnp.where(ok, new, old)
        # after the first evaluation: a unit quasi-Newton step if there is curvature memory,
        # else a step of at most 1 in the largest coordinate
        alpha_cold = jnp.minimum(1.0, 1.0 / jnp.maximum(jnp.max(jnp.abs(g_t)), 1e-12))
        alpha_next = jnp.where(first & (count == 0), alpha_cold, 1.0)
        return dict(x=pick(x_t, st["x"]), f=pick(f_t, st["f"]), aux=pick(aux_t, st["aux"]), g=pick(g_t, st["g"]),
                    d=pick(d_new, st["d"]), alpha=jnp.where(ok, alpha_next, a_shrunk).astype(dt),
                    S=S, Y=Y, rho=rho, count=count, head=head, evals=st["evals"] + 1)

    st = jax.lax.while_loop(keep_going, step, init)
    return InnerResult(st["x"], st["f"], st["aux"], jnp.linalg.norm(st["g"]), st["evals"],
                       Memory(st["S"], st["Y"], st["rho"], st["count"], st["head"]))
