"""Augmented-Lagrangian method for  min f(x)  s.t.  g(x) <= 0, knowing nothing of robots.

Powell-Hestenes-Rockafellar form: the inner problem minimises, by damped Newton steps
(solver/newton.py),

    f(x) + 1/(2 rho) * sum( p(lam + rho g(x))^2 - lam^2 ),

p = max(0, .) or, with ``penalty_width`` > 0 (the default), a smooth version of it, so that the
merit is twice differentiable; then ``lam <- p(lam + rho g) p'(lam + rho g)`` (max(0, lam + rho g)
for the exact p); rho grows when the violation did not fall by ``rho_trigger``. ``g`` also receives
a smoothing temperature, annealed per outer iteration, so that surrogate constraints sharpen as
the solve converges.
"""
from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp

from .newton import newton_minimize

#: the Newton step's Hessian shift at the first outer iteration
NEWTON_SHIFT0 = 1e-4


def positive_part(t, width):
    """max(0, t), or its smooth version width * softplus(t / width) (same units as t) unless width is
    the number 0."""
    if isinstance(width, (int, float)) and width == 0:
        return jnp.maximum(0.0, t)
    return width * jax.nn.softplus(t / width)


def multiplier(t, width):
    """d/dt positive_part(t)^2 / 2: the multiplier estimate max(0, t), or its smooth version."""
    if isinstance(width, (int, float)) and width == 0:
        return jnp.maximum(0.0, t)
    return positive_part(t, width) * jax.nn.sigmoid(t / width)


class ALMOptions(NamedTuple):
    """Solver settings (hashable: they are static under jit)."""

    outer_iterations: int = 25
    newton_iterations: int = 30  # Newton steps per outer iteration
    # a Newton subproblem ends when max |gradient| <= newton_gtol: on 3 ur5 set-B paths of 6 waypoints 1e-4
    # instead of 1e-6 took 99/165/87 instead of 114/295/103 steps for T within 0.001%, 1e-3 gave T 0.07%
    # longer on one of them (benchmarks/inner_solver.py at 561ae47, with each value)
    newton_gtol: float = 1e-4
    # the first penalty: 1 instead of 10 took 2,007 instead of 2,430 steps on the first 20 ur5 set-B paths of
    # 10 waypoints and 3,084 instead of 3,081 on set A (benchmarks/results/rho0_1_{A,B}.md), but 218
    # instead of 173 on 3 set-A paths of 3 waypoints, and on tests/test_payload.py's path ended 0.43% above IPOPT's T
    rho0: float = 10.0
    rho_growth: float = 5.0
    rho_trigger: float = 0.5
    rho_max: float = 1e7
    feasibility_tol: float = 1e-4
    # stop when the objective moved by less than this (relative) over the last outer iteration; on 6
    # set-B paths (benchmarks/results/solver_options.md) 1e-5 took 23% fewer evaluations than 1e-6
    # for T at most 0.0023% longer
    objective_rtol: float = 1e-5
    temperature0: float = 0.3
    # temperature factor per outer iteration: on 3 ur5 set-B paths of 6 waypoints 0.25 instead of 0.5 (with
    # penalty_width 0.1) took 63/113/51 instead of 99/165/87 Newton steps, T 0.004% shorter to 0.008% longer
    # (benchmarks/inner_solver.py at 561ae47)
    temperature_decay: float = 0.25
    temperature_min: float = 1e-3
    # max(0, lam + rho g) in the merit smoothed over penalty_width x temperature in g (0: exact, only once
    # differentiable). On 6 ur5 paths 0.03 took 144 and 490 Newton steps where counting the rows within 1% of
    # their bound as active took 343 and 754; with temperature_decay 0.25, 0.1 took 63/113/51 steps on 3
    # set-B paths where 0.03 took 77/142/59 and 0.3 87/157/79 with T up to 0.05% longer
    penalty_width: float = 0.1
    # outer iterations of the Newton step's peak-only stage (warm_start=True), which only gives the full problem
    # its start: on 6 ur5 paths per set of 10 waypoints, 2 instead of the whole anneal (6-9) took 939 / 915
    # instead of 1159 / 1184 Newton steps in all (sets B / A), T within 0.009% (3: 972 / 1010;
    # benchmarks/results/stage_outer_iterations_{A,B}.md); 1 instead of 2 took 752 / 845 instead of
    # 821 / 943, T within 0.004% (benchmarks/results/stage_outer_iterations_1_{A,B}.md)
    warm_start_outer_iterations: int = 1
    # the peak-only stage's Newton subproblem ends when max |gradient| <= warm_start_gtol (the stage only gives the
    # full problem its start): on the first 20 ur5 paths per set of 10 waypoints 1e-2 instead of 1e-4 took 5% / 8%
    # fewer Newton steps in all (sets A / B), T within 0.11% (benchmarks/results/stage_gtol_{A,B}.md); 1e-1 took
    # more steps than 1e-2 on set-B paths 0-3 (429 against 394), T up to 0.37% longer
    warm_start_gtol: float = 1e-2


class ALMResult(NamedTuple):
    x: jax.Array
    multipliers: jax.Array
    objective: jax.Array
    violation: jax.Array  # max(g) at x, 0 when feasible
    converged: jax.Array  # bool
    outer_iterations: jax.Array
    inner_iterations: jax.Array  # Newton steps in all
    temperature: jax.Array  # smoothing temperature of the last outer iteration


def solve(objective: Callable, constraints: Callable, merit_derivatives: Callable, x0, opts: ALMOptions = ALMOptions(),
          outer_iterations=None, multipliers0=None, newton_gtol=None) -> ALMResult:
    """Solve min objective(x) s.t. constraints(x, temperature) <= 0 from x0 (flat vector).

    merit_derivatives(x, lam, rho, temperature, width) -> (value, gradient, Hessian) of the merit (the
    module docstring, max(0, .) smoothed over ``width`` in g) and constraints(x, temperature): the Newton
    step's model, the Hessian a solver/linear.py Hessian.
    outer_iterations: at most this many outer iterations (int, may be traced; default
    ``opts.outer_iterations``). multipliers0: the multipliers to start from (m,) (default 0). newton_gtol:
    the Newton subproblems' tolerance (may be traced; default ``opts.newton_gtol``).
    """
    dt = x0.dtype
    m = jax.eval_shape(constraints, x0, jnp.asarray(opts.temperature0, dt)).shape[0]
    max_outer = opts.outer_iterations if outer_iterations is None else outer_iterations
    newton_gtol = opts.newton_gtol if newton_gtol is None else newton_gtol

    def temperature(k):
        return jnp.maximum(opts.temperature0 * opts.temperature_decay ** k.astype(dt), opts.temperature_min).astype(dt)

    def outer(carry):
        x, lam, rho, viol_prev, f_prev, done, k, n_inner, _, shift = carry
        temp = temperature(k)
        # the Python 0 keeps max(0, .) exact (positive_part)
        width = opts.penalty_width * temp if opts.penalty_width else 0.0
        w_t = rho * width if opts.penalty_width else 0.0  # the same width in units of lam + rho g

        def lagrangian(z):
            g = constraints(z, temp)
            value = objective(z) + jnp.sum(positive_part(lam + rho * g, w_t) ** 2 - lam**2) / (2.0 * rho)
            return value, g

        at_min_temp = temp <= opts.temperature_min * 1.0001
        # shift: the Hessian shift carried from one outer iteration to the next
        inner = newton_minimize(lagrangian, lambda z: merit_derivatives(z, lam, rho, temp, width), x,
                                jnp.where(done, 0, opts.newton_iterations), newton_gtol, shift)
        x_new, g = inner.x, inner.aux
        viol = jnp.max(jnp.maximum(g, 0.0))
        comp = jnp.max(jnp.abs(jnp.maximum(g, -lam / rho)))
        lam_new = multiplier(lam + rho * g, w_t)
        grow = comp > opts.rho_trigger * viol_prev
        rho_new = jnp.where(grow, jnp.minimum(rho * opts.rho_growth, opts.rho_max), rho)
        f = objective(x_new)
        now_done = at_min_temp & (viol <= opts.feasibility_tol) & (jnp.abs(f - f_prev) <= opts.objective_rtol * jnp.abs(f))
        new = (x_new, lam_new, rho_new, comp, f, now_done, k + 1, n_inner + inner.iterations, viol, inner.shift)
        # under vmap a finished member keeps its state while the others go on
        return jax.tree_util.tree_map(lambda a, b: jnp.where(done, a, b), carry, new)

    def keep_going(carry):
        return ~carry[5] & (carry[6] < max_outer)

    init = (x0, jnp.zeros(m, dt) if multipliers0 is None else multipliers0, jnp.asarray(opts.rho0, dt), jnp.asarray(jnp.inf, dt),
            objective(x0), jnp.asarray(False), jnp.asarray(0), jnp.asarray(0), jnp.asarray(jnp.inf, dt),
            jnp.asarray(NEWTON_SHIFT0, dt))
    x, lam, rho, _, f, done, k, n_inner, viol, _ = jax.lax.while_loop(keep_going, outer, init)
    return ALMResult(x, lam, f, viol, done, k, n_inner, temperature(jnp.maximum(k - 1, 0)))
