"""Implicit differentiation of the planner: gradients of the optimal time T* and of the trajectory
with respect to the waypoints, the limit values and the robot's parameters (e.g. a payload mass).

Nothing here differentiates through the solver's iterations. The solve (``planner._solve_batch``,
pure JAX) runs on stopped-gradient inputs; its converged point is then differentiated with the
optimality conditions of the problem it solved,

    min_x f(x) = T(x) / sum(d0)   s.t.   g(x, theta) <= 0,     theta = (W, limits[, robot]),

using the augmented-Lagrangian multipliers ``lam`` (``Solution.multipliers``) and the smoothing
temperature of the last outer iteration (``Solution.temperature``) as the solver left them.

*The parameterisation is held fixed.* ``nlp.decode`` scales the decision vector by the initial
durations d0 (a function of W and the limits) and by the velocity and acceleration peaks. Those
scales are a change of variables, not part of the problem: differentiating them would add spurious
terms. Every function of theta below evaluates the model at
``x' = encode(decode(x; W_bar, limits_bar), limits)`` (bars: stopped values; d0 a constant),
which equals x at the solution and keeps the physical durations, waypoint velocities and raw
accelerations fixed while theta moves. W still enters through the waypoint projection, the start
pose and the rest torques; the limits through the scaling of every constraint.

*Optimal time: the envelope theorem.* At a KKT point ``dT*/dtheta = sum(d0) * d/dtheta (f + lam .
g)`` at fixed x: one reverse pass of the constraint function, computed with the solve (it also
gives the stationarity residual) and attached as the tangent of T (``jax.custom_jvp``: forward and
reverse mode, ``vmap``), whatever the size of the problem.

*Trajectory: the implicit function theorem.* The knot outputs y(x, theta) (t, q, qd, qdd, tau)
move with x*(theta). With the active set A (multipliers above ``ACTIVE_TOL`` x the largest; at most
size(x) of them) the KKT system ``grad_x L = 0, g_A = 0`` is differentiated and its transpose solved
once per cotangent (``jax.custom_vjp``):

    [ H    J_A^T ] [a]   [ dy/dx^T y_bar ]
    [ J_A    0   ] [b] = [       0       ],  theta_bar = dy/dtheta^T y_bar - L_theta_x a - g_A,theta^T b,

H the Hessian of the Lagrangian in x, J_A the active rows of the constraint Jacobian, L_theta_x the
mixed second derivative. By default (``hessian="fd"``) H, J and L_theta_x are central differences,
coordinate by coordinate in x, of the *exact* (reverse-mode) gradients ``grad_x L, grad_theta L`` and
of g, evaluated by the very program that certifies the solution; dy/dx and dy/dW likewise from the
outputs; the rows of g_A,theta are exact (that program with a unit multiplier per active
constraint). No second-order program is compiled: exact forward-over-reverse AD of the unrolled
inverse dynamics (``hessian="ad"``) compiles for minutes on a CPU; the two agree closely
(``benchmarks/results/gradients.md``). Everything is computed in the forward pass of the VJP (its
backward pass runs in another tracing context, where a compiled program would compile again), so
one backward pass is a few small matrix products. The matrix is singular by
construction along the raw-acceleration components that the waypoint projection removes and
wherever two active constraints coincide (a position bound at a knot is evaluated at the end of one
interval and the start of the next); it is solved by a symmetric eigendecomposition after diagonal
equilibration, dropping eigenvalues below ``RCOND`` (minimum-norm solution, no Tikhonov shift).

*Non-unique optima.* A joint whose motion no active constraint pins down can move in many ways in
the same optimal time: the Lagrangian is flat along it (``free_directions()`` counts such
directions). T* and its gradient are unaffected. A trajectory cotangent that sees such a direction
(its right-hand side has a part that K cannot reach) has no derivative the planner would reproduce
when re-solved: ``free="nan"`` (default) returns NaN for it, ``free="hold"`` the derivative of the
solution that keeps those directions fixed in the solver's coordinates.

*Certification of the gradient.* A gradient is returned only for a solve that converged
(``Solution.converged``: feasible within the solver's tolerance, objective stationary, at the final
temperature) and whose KKT stationarity residual ``max|grad f + J^T lam| / max|grad f|`` is below
``KKT_TOL``. Otherwise every gradient entry of that path is NaN and ``status`` names the reason
(``STATUS_NAMES``). Where complementarity is not strict (``weakly_active`` > 0: a constraint at its
bound without multiplier) the value has a kink and the gradient is one of its one-sided derivatives.

Precision: as ``tg.plan``, the solve runs in float64 by default (``dtype``) whatever W's dtype, where
it runs eagerly (under ``grad``/``vjp``/``jacfwd``, or ``vmap`` over W); traced under ``jit`` it runs
in W's dtype (enable ``jax.enable_x64`` there: a float32 solve reaches a KKT residual of ~1e-2, its
gradient is then reported as not certified). Second derivatives of T* (the tangent G . dtheta has G
held constant) are not provided: they would come out as zero.
"""
from __future__ import annotations

import functools
from typing import NamedTuple, Sequence, Union

import numpy as np
import jax
import jax.flatten_util
import jax.numpy as jnp
from jax import lax

from .limits import Limits
from .problem import nlp
from .problem.grid import Grid
from .robot import payload as _payload
from .robot.model import Robot
from .solver import alm

#: status codes of a differentiable solve (``STATUS_NAMES[code]``)
OK, NOT_CONVERGED, KKT_RESIDUAL = 0, 1, 2
STATUS_NAMES = ("ok", "not_converged", "kkt_residual")
#: largest relative KKT stationarity residual max|grad f + J^T lam| / max|grad f| accepted
KKT_TOL = 1e-3
#: the solver settings for a differentiable solve: the Newton step, each subproblem solved to max |gradient|
#: 1e-7 and the last to a violation of 1e-6, so that T* is a smooth function of the inputs to well within
#: the finite differences' accuracy: on the tests' problem (tests/test_diff.py) central differences of T*
#: over 1e-3 rad of the waypoints were within 0.064% of the implicit gradient in six directions, against
#: 14% with the planner's defaults (1e-4 and 1e-4)
GRADIENT_OPTIONS = alm.ALMOptions(newton_gtol=1e-7, feasibility_tol=1e-6)
#: multipliers above this fraction of the largest define the active set
ACTIVE_TOL = 1e-6
#: a constraint without multiplier this close to its bound (scaled) counts as weakly active
WEAK_GAP = 1e-5
#: relative eigenvalue cut-off of the equilibrated KKT matrix, by dtype size (float64, float32)
RCOND = {8: 1e-7, 4: 1e-3}
#: a cotangent whose equilibrated KKT right-hand side has more than this relative part along the
#: dropped eigen-directions depends on a direction in which the optimum is not unique
CONSISTENCY_TOL = {8: 1e-5, 4: 1e-2}
#: rows of the KKT matrix below this fraction of the largest are round-off (null directions): not equilibrated
EQUILIBRATION_FLOOR = {8: 1e-6, 4: 1e-3}
#: central-difference step of the second derivatives (times max(1, |x_i|)), by dtype size
FD_STEP = {8: 1e-5, 4: 3e-3}
FREE_MODES = ("nan", "hold")
HESSIAN_MODES = ("fd", "ad")


def is_traced(*trees) -> bool:
    """True when any leaf of ``trees`` is a JAX tracer (under grad, jit, vmap, ...)."""
    return any(isinstance(leaf, jax.core.Tracer) for leaf in jax.tree_util.tree_leaves(trees))


def status_name(code) -> str:
    """Name of a concrete status code."""
    return STATUS_NAMES[int(code)]


def _stop(tree):
    return jax.tree_util.tree_map(lambda a: lax.stop_gradient(a) if isinstance(a, jax.core.Tracer) else a, tree)


def _size(dtype) -> int:
    return jnp.dtype(dtype).itemsize


# ---------------------------------------------------------------- the model at fixed scaling


def _fixed(layout, x, W, d0, limits):
    """x re-encoded for ``limits`` so that decode(x', W, limits) keeps the physical variables of
    decode(x, W_bar, limits_bar) (bars: the stopped values) while W and the limits move."""
    durations, V, u = nlp.decode(layout, x, lax.stop_gradient(W), d0, _stop(limits))
    return nlp.encode(layout, durations, V, u, d0, limits)


def _lagrangian(layout, x, lam, temperature, W, d0, limits, robot):
    xf = _fixed(layout, x, W, d0, limits)
    f = nlp.objective(layout, xf, W, d0, limits)
    g = nlp.constraint_values(layout, xf, W, d0, robot, limits, temperature)
    return f + jnp.dot(lam, g), g


def _outputs(layout, x, W, d0, limits, robot):
    """Knot times t (M+1,), q, qd (M+1, n), qdd (M, n), tau at the left end of each interval (M, n)."""
    h, u, q, qd = nlp.motion(layout, _fixed(layout, x, W, d0, limits), W, d0, limits)
    t = jnp.concatenate([jnp.zeros(1, h.dtype), jnp.cumsum(h)])
    tau = _payload.torques(robot, q[:-1], qd[:-1], u)
    return t, q, qd, u, tau


def _theta(W, limits, robot, wrt_robot):
    return (W, limits, robot) if wrt_robot else (W, limits)


@functools.partial(jax.jit, static_argnums=(0, 1))
def _lagrangian_grads(layout, wrt_robot: bool, x, lam, d0, temperature, robot, limits, W):
    """Per path of a batch: (grad_x L, grad_theta L, g) of L = f + lam . g at fixed scaling.

    The one first-order program of this module: it certifies the solution, gives the envelope
    gradient, and (evaluated at shifted x, or with other multipliers) every second derivative and
    constraint-Jacobian product of the implicit function theorem. theta = (W, limits[, robot]);
    the robot part is left out unless asked for (it makes the program dearer to compile).
    """

    def one(x, lam, d0, temperature, Wp):
        def L(z, th):
            return _lagrangian(layout, z, lam, temperature, th[0], d0, th[1], th[2] if wrt_robot else robot)

        (gx, gth), g = jax.grad(L, argnums=(0, 1), has_aux=True)(x, _theta(Wp, limits, robot, wrt_robot))
        return gx, gth, g

    return jax.vmap(one)(x, lam, d0, temperature, W)


# ---------------------------------------------------------------- the solve and its KKT point


class Diagnostics(NamedTuple):
    """Per path: certification of the solution as a KKT point."""

    T: jax.Array  # s, the optimal time of the solve (no gradient)
    status: jax.Array  # int32, STATUS_NAMES
    converged: jax.Array  # bool: the solver's own test
    kkt_residual: jax.Array  # max|grad f + J^T lam| / max|grad f|
    violation: jax.Array  # max scaled constraint violation
    active: jax.Array  # int: multipliers > ACTIVE_TOL x max
    weakly_active: jax.Array  # int: g > -WEAK_GAP without multiplier (non-strict complementarity)
    outer_iterations: jax.Array
    inner_iterations: jax.Array


@functools.partial(jax.jit, static_argnums=0)
def _objective(layout, x, d0, W, limits):
    """T (B,) and grad_x f (B, nx)."""

    def one(x, d0, Wp):
        f = lambda z: nlp.objective(layout, z, Wp, d0, limits)
        return jnp.sum(nlp.decode(layout, x, Wp, d0, limits)[0]), jax.grad(f)(x)

    return jax.vmap(one)(x, d0, W)


@jax.jit
def _summarise(sol, gx, gth, g, T, gf):
    """Diagnostics and the envelope gradient G = sum(d0) grad_theta L (NaN where not certified)."""
    dt = sol.x.dtype
    lam = sol.multipliers
    res = jnp.max(jnp.abs(gx), axis=1) / jnp.maximum(jnp.max(jnp.abs(gf), axis=1), jnp.finfo(dt).tiny)
    active = lam > ACTIVE_TOL * jnp.max(lam, axis=1, keepdims=True)
    weak = (~active) & (g > -WEAK_GAP)
    finite = jnp.all(jnp.isfinite(sol.x), axis=1) & jnp.all(jnp.isfinite(lam), axis=1) & jnp.isfinite(res)
    status = jnp.where(~sol.converged | ~finite, NOT_CONVERGED, jnp.where(res <= KKT_TOL, OK, KKT_RESIDUAL))
    scale = jnp.sum(sol.d0, axis=1) * jnp.where(status == OK, 1.0, jnp.nan).astype(dt)
    G = jax.tree_util.tree_map(lambda a: a * scale.reshape((-1,) + (1,) * (a.ndim - 1)), gth)
    viol = jnp.max(jnp.maximum(g, 0.0), axis=1)
    diag = Diagnostics(T, status.astype(jnp.int32), sol.converged, res, viol, jnp.sum(active, axis=1),
                       jnp.sum(weak, axis=1), sol.outer_iterations, sol.inner_iterations)
    return diag, G


def _kkt_point(layout, wrt_robot, sol, robot, limits, W):
    """(Diagnostics, G) of a batch Solution: G = dT*/d(W, limits[, robot]) per path."""
    gx, gth, g = _lagrangian_grads(layout, wrt_robot, sol.x, sol.multipliers, sol.d0, sol.temperature,
                                   robot, limits, W)
    T, gf = _objective(layout, sol.x, sol.d0, W, limits)
    diag, G = _summarise(sol, gx, gth, g, T, gf)
    return diag, (G if wrt_robot else G + (None,))


def _cast(tree, dtype):
    """Concrete float leaves to ``dtype`` (other leaves as they are); call inside the matching x64 context."""
    def one(a):
        a = np.asarray(a)
        return jnp.asarray(a, dtype) if np.issubdtype(a.dtype, np.floating) else jnp.asarray(a)

    return jax.tree_util.tree_map(one, tree)


def _canonical(tree):
    """Concrete JAX arrays as NumPy arrays (tracers as they are), so that the compiled programs see the same
    inputs whatever made them: a weakly typed ``jnp.asarray(2.0)``, or an array committed to a device (an
    optimiser's output), would each compile the solve again."""
    return jax.tree_util.tree_map(
        lambda a: np.asarray(a) if isinstance(a, jax.Array) and not isinstance(a, jax.core.Tracer) else a, tree)


def _at_dtype(dtype, like, fn, *args):
    """fn(*args) computed in ``dtype`` (concrete args cast to it), the result cast back to ``like``'s dtype."""
    with jax.enable_x64(jnp.dtype(dtype) == jnp.float64):
        hi = jax.device_get(fn(*_cast(args, dtype)))
    return _cast(hi, like), hi


def _stage(grid: Grid, options: alm.ALMOptions, warm_start: bool, wrt_robot: bool, dtype, robot, limits, W):
    """((Solution, Diagnostics, G), the same in ``dtype`` or None) of paths W (B, N+1, n): the solve
    and its KKT point.

    Inputs carry no gradient (the caller stops them). Called eagerly (concrete inputs: under
    ``grad`` alone) it runs in ``dtype`` (float64 by default, as ``plan``; the results are cast to
    W's dtype) and the same compiled ``planner._solve_batch`` as ``plan``. Under ``vmap`` over W
    alone the mapped axis is folded into the batch axis, so ``vmap`` of a single-path solve runs the
    programs compiled for a batch of that size, not second, nested programs; traced (under ``jit``,
    or ``vmap`` over a limit) the solve runs in W's dtype.
    """
    staged = _staged(grid, options, warm_start, wrt_robot)
    robot, limits, W = _canonical((robot, limits, W))
    if is_traced(robot, limits, W):
        return staged(robot, limits, W), None
    if dtype is None or jnp.dtype(dtype) == W.dtype:
        return staged.run(robot, limits, W), None
    return _at_dtype(dtype, W.dtype, staged.run, robot, limits, W)


@functools.lru_cache(maxsize=None)
def _staged(grid: Grid, options: alm.ALMOptions, warm_start: bool, wrt_robot: bool):
    from . import planner  # planner dispatches to this module: import at call time

    def run(robot, limits, W):
        sol = planner._solve_exported(robot, limits, W, grid, options, warm_start, jnp.ones(W.shape[0], bool))
        diag, G = _kkt_point(nlp.Layout(grid, robot.n), wrt_robot, sol, robot, limits, W)
        return sol, diag, G

    staged = jax.custom_batching.custom_vmap(run)
    staged.run = run

    @staged.def_vmap
    def _rule(axis_size, in_batched, robot, limits, W):
        robot_b, limits_b, W_b = in_batched
        if W_b and not any(jax.tree_util.tree_leaves((robot_b, limits_b))):
            fold = lambda a: a.reshape((axis_size * a.shape[1],) + a.shape[2:])
            out = run(robot, limits, fold(W))
            out = jax.tree_util.tree_map(lambda a: a.reshape((axis_size, a.shape[0] // axis_size) + a.shape[1:]), out)
        else:
            axes = jax.tree_util.tree_map(lambda b: 0 if b else None, (robot_b, limits_b, W_b))
            out = jax.vmap(run, in_axes=axes)(robot, limits, W)
        return out, jax.tree_util.tree_map(lambda _: True, out)

    return staged


@jax.custom_jvp
def _attach(T0, G, theta):
    """T0 (B,) with the tangent G . dtheta (G: the envelope gradient per path, theta = (W, limits, robot))."""
    return T0


@_attach.defjvp
def _attach_jvp(primals, tangents):
    T0, G, _ = primals
    GW, GL, GR = G
    dW, dL, dR = tangents[2]
    dT = jnp.einsum("b...,b...->b", GW, jnp.asarray(dW, GW.dtype))
    pairs = [(GL, dL)] + ([(GR, dR)] if GR is not None else [])
    for g, d in zip(*(jax.tree_util.tree_leaves([p[i] for p in pairs]) for i in (0, 1))):
        dT = dT + jnp.einsum("b...,...->b", g, jnp.asarray(d, g.dtype))
    return T0, dT.astype(T0.dtype)


# ---------------------------------------------------------------- trajectory: implicit function theorem


class _Sol(NamedTuple):
    """Float fields of a batch solution that the trajectory VJP needs (no gradient flows into them)."""

    x: jax.Array
    d0: jax.Array
    lam: jax.Array
    temperature: jax.Array
    ok: jax.Array  # 1.0 where the gradient is certified, else 0.0


class _Factor(NamedTuple):
    """The active-set KKT system of each path, factorised (symmetric eigendecomposition)."""

    d: jax.Array  # (B, nx + k) equilibration
    V: jax.Array  # (B, nx + k, nx + k) eigenvectors
    w: jax.Array  # (B, nx + k) eigenvalues of the equilibrated matrix
    w_inv: jax.Array  # pseudo-inverse of the eigenvalues (0 where dropped)
    L_theta_x: jax.Array  # (B, n_theta, nx) d/dx of grad_theta L, theta flattened per path
    Y_x: jax.Array  # (B, n_y, nx) d(knot outputs)/dx, outputs flattened per path
    Y_W: jax.Array  # (B, n_y, (N+1) n) d(knot outputs)/dW at fixed x
    g_theta_A: jax.Array  # (B, k, n_theta) d g_A / d theta (active slots; zero rows elsewhere)
    idx: jax.Array  # (B, k) constraint index of each active slot
    active: jax.Array  # (B, k) bool
    free: jax.Array  # (B,) int: dropped eigen-directions in x beyond the projection's null space


def _flat_paths(tree, B):
    """Leaves with a leading axis B -> (B, total)."""
    return jnp.concatenate([jnp.reshape(a, (B, -1)) for a in jax.tree_util.tree_leaves(tree)], axis=1)


@functools.partial(jax.jit, static_argnums=0)
def _factorise(layout, H, L_theta_x, J, Y_x, Y_W, lam) -> _Factor:
    """Batch: the active-set KKT matrix from H (B, nx, nx), J (B, m, nx), equilibrated and eigendecomposed."""
    dt = H.dtype
    nx, m = H.shape[-1], lam.shape[-1]
    k = min(m, nx)

    def one(H, J, lam):
        lamA, idx = lax.top_k(lam, k)
        active = lamA > ACTIVE_TOL * jnp.max(lam)
        JA = J[idx] * active[:, None].astype(dt)
        K = jnp.block([[0.5 * (H + H.T), JA.T], [JA, jnp.diag(jnp.where(active, 0.0, 1.0).astype(dt))]])
        row = jnp.max(jnp.abs(K), axis=1)
        # rows that vanish up to round-off (the projection's null directions) are not scaled up
        d = jnp.where(row > EQUILIBRATION_FLOOR[_size(dt)] * jnp.max(row), 1.0 / jnp.sqrt(row), 1.0)
        w, V = jnp.linalg.eigh(K * d[:, None] * d[None, :])
        keep = jnp.abs(w) > RCOND[_size(dt)] * jnp.max(jnp.abs(w))
        w_inv = jnp.where(keep, 1.0 / jnp.where(keep, w, 1.0), 0.0)
        in_x = jnp.sum(V[:nx] ** 2, axis=0) > 0.5
        free = jnp.sum(~keep & in_x) - 2 * layout.grid.N * layout.n
        return d, V, w, w_inv, idx, active, free

    d, V, w, w_inv, idx, active, free = jax.vmap(one)(H, J, lam)
    return _Factor(d, V, w, w_inv, L_theta_x, Y_x, Y_W, jnp.zeros((H.shape[0], k, L_theta_x.shape[1]), dt),
                   idx, active, free)


def _central_columns(f, base, steps, shift):
    """Columns (f(base + step_i e_i) - f(base - step_i e_i)) / (2 step_i), i over the last axis of
    ``steps`` (B, k); ``shift(base, i, h)`` adds h (B,) to coordinate i of every path. Returns a tuple
    of arrays (B, ..., k). Eagerly a Python loop (the compiled f is reused: nothing new compiles);
    under a trace one ``lax.map`` (a single call site of f)."""
    k = steps.shape[-1]

    def column(i):
        h = steps[:, i]
        plus, minus = f(shift(base, i, h)), f(shift(base, i, -h))
        return tuple((p - q) / (2.0 * h.reshape((-1,) + (1,) * (p.ndim - 1))) for p, q in zip(plus, minus))

    if is_traced(base, steps):
        cols = lax.map(column, jnp.arange(k))
    else:
        cols = tuple(jnp.stack(c) for c in zip(*[column(i) for i in range(k)]))
    return tuple(jnp.moveaxis(c, 0, -1) for c in cols)


def _shift_x(x, i, h):
    return x.at[:, i].add(h)


def _derivatives_fd(layout, wrt_robot, sol: _Sol, W, limits, robot):
    """(H, L_theta_x, J, Y_x, Y_W) per path by central differences of exact first derivatives
    (H, L_theta_x: of grad_x L, grad_theta L; J: of g) and of the knot outputs (Y_x, Y_W)."""
    B, nx = sol.x.shape
    dt = sol.x.dtype
    step = FD_STEP[_size(dt)]

    def grads(x):
        gx, gth, g = _lagrangian_grads(layout, wrt_robot, x, sol.lam, sol.d0, sol.temperature, robot, limits, W)
        return gx, _flat_paths(gth, B), g

    def outputs_at(x, Wq):
        return (_flat_paths(_outputs_batch(layout, False, sol._replace(x=x), Wq, limits, robot), B),)

    steps_x = step * jnp.maximum(1.0, jnp.abs(sol.x))
    H, Ltx, J = _central_columns(grads, sol.x, steps_x, _shift_x)
    (Y_x,) = _central_columns(lambda x: outputs_at(x, W), sol.x, steps_x, _shift_x)
    Wf = W.reshape(B, -1)
    shift_W = lambda Wf, i, h: Wf.at[:, i].add(h)
    (Y_W,) = _central_columns(lambda Wf: outputs_at(sol.x, Wf.reshape(W.shape)), Wf,
                              step * jnp.maximum(1.0, jnp.abs(Wf)), shift_W)
    return H, Ltx, J, Y_x, Y_W


@functools.partial(jax.jit, static_argnums=(0, 1))
def _derivatives_ad(layout, wrt_robot, sol: _Sol, W, limits, robot):
    """(H, L_theta_x, J, Y_x, Y_W) per path by exact AD (forward-over-reverse: minutes to compile on a CPU)."""

    def one(x, lam, d0, temperature, Wp):
        def grads(z):
            def L(z, th):
                return _lagrangian(layout, z, lam, temperature, th[0], d0, th[1], th[2] if wrt_robot else robot)

            (gx, gth), g = jax.grad(L, argnums=(0, 1), has_aux=True)(z, _theta(Wp, limits, robot, wrt_robot))
            return gx, jax.flatten_util.ravel_pytree(gth)[0], g

        Y = lambda z, Wq: jax.flatten_util.ravel_pytree(_outputs(layout, z, Wq, d0, limits, robot))[0]
        Y_x, Y_W = jax.jacfwd(Y, argnums=(0, 1))(x, Wp)
        return (*jax.jacfwd(grads)(x), Y_x, Y_W.reshape(Y_W.shape[0], -1))

    return jax.vmap(one)(sol.x, sol.lam, sol.d0, sol.temperature, W)


def _ift_factor(layout, wrt_robot, hessian, sol: _Sol, W, limits, robot) -> _Factor:
    """Everything the backward pass needs, computed here, in the forward pass.

    (The backward pass of ``jax.vjp`` runs in another tracing context: a compiled program called
    from it would be traced and compiled a second time.) The rows of d g_A / d theta come from the
    Lagrangian's program with a unit multiplier on each active constraint (grad_theta f = 0)."""
    derivatives = _derivatives_fd if hessian == "fd" else _derivatives_ad
    H, Ltx, J, Y_x, Y_W = derivatives(layout, wrt_robot, sol, W, limits, robot)
    fac = _factorise(layout, H, Ltx, J, Y_x, Y_W, sol.lam)
    B, m = sol.lam.shape

    def row(j):
        unit = jax.nn.one_hot(fac.idx[:, j], m, dtype=sol.x.dtype)
        gth = _lagrangian_grads(layout, wrt_robot, sol.x, unit, sol.d0, sol.temperature, robot, limits, W)[1]
        return (_flat_paths(gth, B) * fac.active[:, j : j + 1].astype(sol.x.dtype),)

    if is_traced(sol, W, limits, robot):
        (rows,) = lax.map(row, jnp.arange(fac.idx.shape[1]))
        g_theta_A = jnp.moveaxis(rows, 0, 1)
    else:  # only the slots active on some path
        used = int(np.max(np.sum(np.asarray(fac.active), axis=1)))
        g_theta_A = fac.g_theta_A
        if used:
            g_theta_A = g_theta_A.at[:, :used].set(jnp.stack([row(j)[0] for j in range(used)], axis=1))
    return fac._replace(g_theta_A=g_theta_A)


@functools.partial(jax.jit, static_argnums=(0, 1))
def _outputs_batch(layout, wrt_robot, sol: _Sol, W, limits, robot):
    return jax.vmap(lambda x, d0, Wp: _outputs(layout, x, Wp, d0, limits, robot))(sol.x, sol.d0, W)


@functools.partial(jax.jit, static_argnums=(0, 1))
def _outputs_vjp(layout, wrt_robot, sol: _Sol, W, limits, robot, y_bar):
    """Per path: (dy/dx^T y_bar, dy/dtheta^T y_bar)."""

    def one(x, d0, Wp, yb):
        Y = lambda z, th: _outputs(layout, z, th[0], d0, th[1], th[2] if wrt_robot else robot)
        return jax.vjp(Y, x, _theta(Wp, limits, robot, wrt_robot))[1](yb)

    return jax.vmap(one)(sol.x, sol.d0, W, y_bar)


@functools.partial(jax.jit, static_argnums=(0,))
def _kkt_solve(free: str, fac: _Factor, y_bar_flat):
    """Per path: theta_bar (flat) of the IFT terms L_theta_x a + g_A,theta^T b, the direct W term, and
    whether the cotangent is determined ([a; b] = K^+ [dy/dx^T y_bar; 0])."""
    dt = y_bar_flat.dtype
    nx = fac.Y_x.shape[-1]

    def one(d, V, w_inv, Ltx, Y_x, Y_W, gthA, active, yb):
        rhs = d * jnp.concatenate([Y_x.T @ yb, jnp.zeros(d.shape[0] - nx, dt)])
        c = V.T @ rhs
        ab = d * (V @ (w_inv * c))
        a, b = ab[:nx], ab[nx:] * active.astype(dt)
        unreached = jnp.sqrt(jnp.sum(jnp.where(w_inv == 0.0, c**2, 0.0)))
        determined = unreached <= CONSISTENCY_TOL[_size(dt)] * jnp.linalg.norm(rhs)
        return Ltx @ a + gthA.T @ b, Y_W.T @ yb, determined

    ift, direct_W, determined = jax.vmap(one)(fac.d, fac.V, fac.w_inv, fac.L_theta_x, fac.Y_x, fac.Y_W,
                                             fac.g_theta_A, fac.active, y_bar_flat)
    if free == "hold":
        determined = jnp.ones_like(determined)
    return ift, direct_W, determined


def _ift_vjp(layout, wrt_robot, free, sol: _Sol, fac: _Factor, W, limits, robot, y_bar):
    """theta_bar = dy/dtheta^T y_bar - L_theta_x a - g_A,theta^T b, with [a; b] = K^+ [dy/dx^T y_bar; 0].

    The outputs depend on the limits only through the scaling, which is held fixed: their direct
    term is zero; on the robot (tau) through an exact reverse pass, compiled only when asked for."""
    B = sol.x.shape[0]
    ift, direct_W, determined = _kkt_solve(free, fac, _flat_paths(y_bar, B))
    template = _theta(W[0], limits, robot, wrt_robot)
    ift = jax.vmap(jax.flatten_util.ravel_pytree(template)[1])(ift)
    direct = (direct_W.reshape(W.shape),) + tuple(jax.tree_util.tree_map(jnp.zeros_like, ift[1:]))
    if wrt_robot:
        direct = direct[:2] + (_outputs_vjp(layout, True, sol, W, limits, robot, y_bar)[1][2],)
    ok = (sol.ok > 0.5) & determined
    nan = jnp.where(ok, 1.0, jnp.nan).astype(sol.x.dtype)
    out = jax.tree_util.tree_map(lambda dd, i: (dd - i) * nan.reshape((B,) + (1,) * (dd.ndim - 1)), direct, ift)
    gW = out[0]
    shared = [jax.tree_util.tree_map(lambda v: jnp.sum(v, axis=0), o) for o in out[1:]]
    return (gW, *shared) if wrt_robot else (gW, shared[0], None)


def _hi(sol_hi, sol, W, limits, robot):
    """True when the forward pass can run in the solve's dtype (sol_hi, concrete) rather than W's."""
    return sol_hi is not None and not is_traced(sol, W, limits, robot)


@functools.partial(jax.custom_vjp, nondiff_argnums=(0, 1, 2, 3))
def _trajectory(layout, wrt_robot, free, hessian, sol: _Sol, W, limits, robot, sol_hi):
    """Knot outputs of a batch (t, q, qd, qdd, tau), with the implicit-function-theorem VJP.

    sol_hi: the solution in the solve's dtype when it differs from W's (eager only), or None."""
    if _hi(sol_hi, sol, W, limits, robot):
        run = lambda s, W, limits, robot: _outputs_batch(layout, wrt_robot, s, W, limits, robot)
        return _at_dtype(sol_hi.x.dtype, W.dtype, run, sol_hi, W, limits, robot)[0]
    return _outputs_batch(layout, wrt_robot, sol, W, limits, robot)


def _trajectory_fwd(layout, wrt_robot, free, hessian, sol, W, limits, robot, sol_hi):
    def run(s, W, limits, robot):
        fac = _ift_factor(layout, wrt_robot, hessian, s, W, limits, robot)
        return _outputs_batch(layout, wrt_robot, s, W, limits, robot), fac

    if _hi(sol_hi, sol, W, limits, robot):
        out, fac = _at_dtype(sol_hi.x.dtype, W.dtype, run, sol_hi, W, limits, robot)[0]
    else:
        out, fac = run(sol, W, limits, robot)
    return out, (sol, fac, W, limits, robot, sol_hi)


def _trajectory_bwd(layout, wrt_robot, free, hessian, res, y_bar):
    sol, fac, W, limits, robot, sol_hi = res
    gW, gL, gR = _ift_vjp(layout, wrt_robot, free, sol, fac, W, limits, robot, y_bar)
    if gR is None:
        gR = jax.tree_util.tree_map(jnp.zeros_like, robot)
    zeros = lambda t: jax.tree_util.tree_map(jnp.zeros_like, t)
    return zeros(sol), gW, gL, gR, zeros(sol_hi)


_trajectory.defvjp(_trajectory_fwd, _trajectory_bwd)


# ---------------------------------------------------------------- public API


class TracedTrajectory(NamedTuple):
    """Knot arrays of a differentiable solve, named as `totgc_jax.Trajectory` (leading axis B for a batch)."""

    t: jax.Array  # (M+1,) s
    q: jax.Array  # (M+1, n)
    qd: jax.Array  # (M+1, n)
    qdd: jax.Array  # (M, n)
    tau: jax.Array  # (M, n) at the left end of each interval
    waypoint_index: np.ndarray  # (N+1,)


class DiffPlan:
    """What :func:`totgc_jax.plan` returns when its inputs are traced (under grad, jit, vmap).

    ``T`` is differentiable (envelope theorem; forward and reverse mode); ``trajectory`` too
    (implicit function theorem, reverse mode, built on first access). ``status`` is an int32 code
    per path (``STATUS_NAMES``: 0 ok, 1 not_converged, 2 kkt_residual); every gradient of a path
    whose status is not 0 is NaN. Nothing is certified in float64 here (that needs concrete
    values): call ``plan`` outside the trace to certify a trajectory.
    """

    def __init__(self, robot, limits, W, layout, solution, diagnostics, G, single, hi=None):
        self._robot, self._limits, self._W, self._layout = robot, limits, W, layout
        self.solution = solution  # planner.Solution (leading axis B), no gradient
        self.diagnostics = diagnostics  # Diagnostics (leading axis B)
        self._single = single
        self._hi = hi  # (Solution, Diagnostics) in the solve's dtype when it is not W's, else None
        T = _attach(diagnostics.T, G, (W, limits, robot))
        self.T = T[0] if single else T
        self._trajectories = {}

    def _pick(self, a):
        return a[0] if self._single else a

    @property
    def status(self):
        return self._pick(self.diagnostics.status)

    @property
    def converged(self):
        """True where the gradient is certified (status ok)."""
        return self._pick(self.diagnostics.status == OK)

    @property
    def kkt_residual(self):
        return self._pick(self.diagnostics.kkt_residual)

    def _sol(self, hi: bool = False):
        if hi:
            if self._hi is None:
                return None
            s, diag = self._hi
            ok = (np.asarray(diag.status) == OK).astype(np.asarray(s.x).dtype)
        else:
            s, ok = self.solution, (self.diagnostics.status == OK).astype(self.solution.x.dtype)
        return _Sol(s.x, s.d0, s.multipliers, s.temperature, ok)

    @property
    def trajectory(self) -> TracedTrajectory:
        """The knot trajectory; its gradient is NaN for a cotangent that sees a non-unique direction."""
        return self.get_trajectory()

    def get_trajectory(self, free: str = "nan", hessian: str = "fd") -> TracedTrajectory:
        """The knot trajectory, differentiable by the implicit function theorem (module docstring).

        free: ``"nan"`` (default) gives NaN for a gradient that depends on a direction in which the
            optimum is not unique; ``"hold"`` the derivative that keeps those directions fixed.
        hessian: ``"fd"`` (default) second derivatives and output Jacobians by central differences
            of exact first derivatives; ``"ad"`` all by exact AD (minutes of compilation).
        """
        if free not in FREE_MODES:
            raise ValueError(f"free must be one of {FREE_MODES}, got {free!r}")
        if hessian not in HESSIAN_MODES:
            raise ValueError(f"hessian must be one of {HESSIAN_MODES}, got {hessian!r}")
        if (free, hessian) not in self._trajectories:
            out = _trajectory(self._layout, is_traced(self._robot), free, hessian, self._sol(), self._W,
                              self._limits, self._robot, self._sol(hi=True))
            self._trajectories[free, hessian] = TracedTrajectory(*map(self._pick, out),
                                                                 self._layout.grid.waypoint_index)
        return self._trajectories[free, hessian]

    def kkt_factor(self, hessian: str = "fd") -> _Factor:
        """The factorised active-set KKT system of every path (for inspection)."""
        W, limits, robot = lax.stop_gradient(self._W), _stop(self._limits), _stop(self._robot)
        run = lambda s, W, limits, robot: _ift_factor(self._layout, False, hessian, s, W, limits, robot)
        sol_hi = self._sol(hi=True)
        if _hi(sol_hi, self._sol(), W, limits, robot):
            return _at_dtype(sol_hi.x.dtype, W.dtype, run, sol_hi, W, limits, robot)[0]
        return run(_stop(self._sol()), W, limits, robot)

    def free_directions(self):
        """Per path: directions of the decision vector along which the optimum is not unique (beyond
        the components the waypoint projection removes); 0 where the trajectory is locally unique."""
        return self._pick(self.kkt_factor().free)


def _prepare(robot: Robot, limits: Limits, W, intervals_per_segment):
    W = jnp.asarray(W)
    if not jnp.issubdtype(W.dtype, jnp.floating):
        W = W.astype(float)
    if W.ndim not in (2, 3):
        raise ValueError(f"waypoints must have shape (N+1, n) or (B, N+1, n), got {W.shape}")
    if W.shape[-1] != robot.n:
        raise ValueError(f"waypoints have {W.shape[-1]} joints, robot {robot.name} has {robot.n}")
    if W.shape[-2] < 2:
        raise ValueError(f"a path needs at least 2 waypoints, got {W.shape[-2]}")
    if not is_traced(limits):
        limits.validate(robot)
    single = W.ndim == 2
    Wb = W[None] if single else W
    grid = Grid.make(intervals_per_segment, Wb.shape[1] - 1)
    return Wb, single, grid


def plan(robot: Robot, limits: Limits, W, intervals_per_segment: Union[int, Sequence[int]] = 10, *,
         warm_start: bool = True, options: alm.ALMOptions = GRADIENT_OPTIONS, dtype=jnp.float64,
         payload=None) -> DiffPlan:
    """Differentiable solve of one path (N+1, n) or a batch (B, N+1, n): a :class:`DiffPlan`.

    ``totgc_jax.plan`` calls this when W, a limit value or a robot parameter is a JAX tracer.
    Differentiable with respect to W, every array of ``limits`` and every array of ``robot``.
    The position limits and rest feasibility are not pre-checked here (they need concrete values):
    an infeasible path shows as status ``not_converged``.

    dtype: of the solve, float64 by default as for ``tg.plan``, whatever W's dtype (under
    ``jax.grad`` with x64 off W is float32: the solve, its KKT point and the trajectory's KKT system
    run in float64 and the results are cast to float32). Where the solve is itself traced (under
    ``jit``, or ``vmap`` over a limit) it runs in W's dtype. ``tg.plan``'s ``chunk_size`` and
    ``progress`` do not apply here. ``payload`` (one per segment, as for ``tg.plan``) is
    differentiable too: its masses, centres of mass and inertias are robot parameters.
    """
    from . import planner  # planner dispatches to this module: import at call time

    planner.check_warm_start(warm_start)
    robot = _payload.load(robot, payload, np.shape(W)[-2] - 1)
    if limits.tool_speed is not None and not is_traced(limits):
        limits.tool_speed.check_segments(np.shape(W)[-2] - 1)
    Wb, single, grid = _prepare(robot, limits, W, intervals_per_segment)
    layout = nlp.Layout(grid, robot.n)
    wrt_robot = is_traced(robot)
    (sol, diag, G), hi = _stage(grid, options, warm_start, wrt_robot, dtype, _stop(robot), _stop(limits),
                                lax.stop_gradient(Wb))
    return DiffPlan(robot, limits, Wb, layout, sol, diag, G, single, None if hi is None else hi[:2])


def optimal_time(robot: Robot, limits: Limits, W, intervals_per_segment=10, *, warm_start: bool = True,
                 options: alm.ALMOptions = GRADIENT_OPTIONS, dtype=jnp.float64, payload=None):
    """T* (s) of path W (N+1, n) -> scalar, or a batch (B, N+1, n) -> (B,); differentiable (NaN
    gradient where the solve is not certified, see :func:`plan` and ``DiffPlan.status``)."""
    return plan(robot, limits, W, intervals_per_segment, warm_start=warm_start, options=options, dtype=dtype,
                payload=payload).T


class DiffSolution(NamedTuple):
    """Differentiable outputs of :func:`solve_differentiable` (leading axis B for a batch)."""

    T: jax.Array
    t: jax.Array
    q: jax.Array
    qd: jax.Array
    qdd: jax.Array
    tau: jax.Array
    status: jax.Array
    converged: jax.Array  # bool: status == ok
    diagnostics: Diagnostics


def solve_differentiable(robot: Robot, limits: Limits, W, intervals_per_segment=10, *, free: str = "nan",
                         warm_start: bool = True, options: alm.ALMOptions = GRADIENT_OPTIONS,
                         dtype=jnp.float64, payload=None) -> DiffSolution:
    """T* and the knot trajectory (t, q, qd, qdd, tau), all differentiable, with the status per path."""
    p = plan(robot, limits, W, intervals_per_segment, warm_start=warm_start, options=options, dtype=dtype,
             payload=payload)
    tr = p.get_trajectory(free)
    diag = jax.tree_util.tree_map(p._pick, p.diagnostics)
    return DiffSolution(p.T, tr.t, tr.q, tr.qd, tr.qdd, tr.tau, p.status, p.converged, diag)
