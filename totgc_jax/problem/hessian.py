"""Gradient and structured Gauss-Newton Hessian of the augmented-Lagrangian merit of one path.

The merit (PHR form, solver/alm.py) of multipliers lam (m,) and penalty rho is

    phi(x) = f(x) + 1/(2 rho) sum_r ( p(lam_r + rho g_r(x))^2 - lam_r^2 ),

p = max(0, .) or its smooth version (alm.positive_part). Its gradient is exact; its Hessian is a
model built from the problem's structure instead of dense AD:

- *The interval states are segment-local.* The position and velocity at the start of every interval
  and its acceleration S (m, 3n) in segment i depend only on that segment's variables xi_i
  (nlp.segment_variables, 1 + 2n + m n of them): one small forward Jacobian per segment,
  J_i = dS_i/dxi_i. The node states P (m, 9, 3n) are linear in S for a fixed interval length h
  (grid.interval_nodes): P_j = T_j(h) S + (dP_j/dh) dh, so every node-local term is summed over the
  9 nodes of its interval before it meets J_i.
- *The peak rows are node-local.* Every peak row reads one node (torque, position at every node;
  velocity, acceleration and parabola vertex at an interval's first node), so their part of the
  Hessian in P is block diagonal: 3n x 3n per node, from Hessian-vector products whose tangent
  seeds the same components at every node at once (compressed AD): a row reads one joint, so 3
  products each seed one quantity (position, velocity, acceleration) of every joint (3n with a
  tool-speed limit, whose rows read every joint). The RMS rows' multiplier-weighted
  curvature is node-local too: they are linear in x^2 at the nodes (x the velocity or torque), with
  weights c = d(mu . g_rms)/d(x^2), one reverse pass (each node weighted by the multipliers of the
  windows that cover it).
- *Torques enter by their Jacobian only* (Gauss-Newton in the inverse dynamics): the torque rows'
  curvature in P is J_tau^T D J_tau per node, D their curvature in the torques (diagonal: every row
  reads one torque), J_tau (with the torques) from the analytic derivatives of the inverse dynamics
  (robot.dynamics.inverse_dynamics_derivatives); their second derivatives are left out.
- *The curvature of the state map* weighted by the merit's gradient in P: P is linear in a
  segment's other variables for a fixed duration, so one Hessian-vector product per segment (the
  duration's row and column).
- *The coupled rows* (whole-motion and window RMS) add the Gauss-Newton term
  sum_r a_r grad g_r grad g_r^T (a_r the merit's second derivative in g_r): the ``coupled_rows``
  largest, their gradients by one reverse pass each through that row alone, in the one signal it reads
  (constraints.rms_row).

The Hessian stays in that form, a solver/linear.BlockHessian: one block per segment (its duration and
accelerations its own, its waypoint velocities shared with its neighbours) and the coupled rows'
gradients G (the term G^T G), which the Newton step factors block by block.

Left out: the inverse dynamics' second derivatives, the RMS rows' multiplier-weighted second
derivatives in the durations (the window edges and cell lengths move with them), the Gauss-Newton
term of coupled rows beyond the ``coupled_rows`` largest, and the vertex rows' second derivatives
in the interval lengths.
"""
from __future__ import annotations

import functools

import numpy as np
import jax
import jax.numpy as jnp

from ..robot import payload as _payload
from ..solver import alm, linear
from . import constraints as C
from . import nlp
from .grid import interval_nodes

#: coupled (RMS) rows whose Gauss-Newton term enters the Hessian, the largest lam + rho g first
COUPLED_ROWS = 64


def coupled_rows(layout: nlp.Layout) -> int:
    """The coupled rows whose Gauss-Newton term a Newton step takes: one per four variables of the
    problem, at most `COUPLED_ROWS` (the measurements behind it: docs/solver.md, the Hessian model)."""
    return min(COUPLED_ROWS, max(1, layout.size // 4))


def _exact(width) -> bool:
    return isinstance(width, (int, float)) and width == 0


def _phr(lam, rho, g, width):
    """sum(p(lam + rho g)^2) / (2 rho) (the constant -lam^2 term left out), p = alm.positive_part."""
    return jnp.sum(alm.positive_part(lam + rho * g, 0.0 if _exact(width) else rho * width) ** 2) / (2.0 * rho)


def _weights(t, rho, width):
    """First and second derivative of p(t)^2 / (2 rho) in g (t = lam + rho g, p = alm.positive_part of
    width rho ``width``): the multiplier (alm.multiplier) and the curvature."""
    if _exact(width):
        return alm.multiplier(t, 0.0), rho * (t > 0)
    w = rho * width
    p, sig = alm.positive_part(t, w), jax.nn.sigmoid(t / w)
    return alm.multiplier(t, w), rho * (sig**2 + p * sig * (1.0 - sig) / w)


def merit_derivatives(layout: nlp.Layout, x, W, d0, robot, limits, temperature, lam, rho, coupled_rows: int,
                      width=0.0, rms_weight=1.0):
    """Value, gradient (size,) and Gauss-Newton Hessian (a solver/linear.BlockHessian: the segments' blocks
    and the coupled rows' term) of the merit at x (module
    docstring), max(0, .) smoothed over ``width`` (in g, alm.positive_part; the number 0: the PHR merit),
    and the constraint values g (m,) at x, the RMS rows times ``rms_weight`` (nlp.constraint_values)."""
    n, grid = layout.n, layout.grid
    m, N = grid.m, grid.N
    dt = x.dtype
    idx = layout.segment_index()

    def starts(xi, Wa, Wb, d):  # interval start states S (m, 3n) and the duration
        q, qd, u, duration = nlp.segment_start_states(layout, xi, Wa, Wb, d, limits)
        return jnp.concatenate([q, qd, u], axis=-1), duration

    def expand(S, h):  # S (m, 3n) -> node states P (m, 9, 3n) of intervals of length h
        qn, qdn = interval_nodes(S[:, :n], S[:, n:2 * n], S[:, 2 * n:], h)
        return jnp.concatenate([qn, qdn, jnp.broadcast_to(S[:, None, 2 * n:], qn.shape)], axis=-1)

    def with_jacobian(xi, Wa, Wb, d):
        return starts(xi, Wa, Wb, d), jax.jacfwd(starts)(xi, Wa, Wb, d)

    xi = nlp.segment_variables(layout, x)
    (S, dur), (JS, Jdur) = jax.vmap(with_jacobian)(xi, W[:-1], W[1:], d0)  # JS (N, m, 3n, size_i)
    h = dur / m
    P = jax.vmap(expand)(S, h).reshape(grid.M, 9, 3 * n)
    rest = nlp.rest_torques(robot, W)
    lam_peak_size = jax.eval_shape(lambda: nlp.peak_values(_states(P, dur, m), _torques(robot, P), limits,
                                                           robot)).shape[0]
    lam_peak, lam_rms = lam[:lam_peak_size], lam[lam_peak_size:]
    rms = nlp.has_rms(limits)

    def rms_rows(qd2, tau2, dur):
        return rms_weight * nlp.rms_values(_states(P, dur, m), qd2, tau2, rest, limits, temperature)

    # the merit and its gradient from one pass through each part: the torques, the peak rows, the RMS rows
    tau, J_tau = _torque_jacobian(robot, P)  # (M, 9, n), (M, 9, n, 3n)
    qd2, tau2 = P[..., n:2 * n] ** 2, tau**2
    g_peak, peak_vjp = jax.vjp(lambda P, dur, tau: nlp.peak_values(_states(P, dur, m), tau, limits, robot), P, dur, tau)
    mu_peak, a_peak = _weights(lam_peak + rho * g_peak, rho, width)
    objective, d_objective = jax.value_and_grad(nlp.objective_of_durations)(dur, d0)
    value = objective + _phr(lam_peak, rho, g_peak, width) - jnp.sum(lam**2) / (2.0 * rho)
    cP, cdur, c_torque = peak_vjp(mu_peak)  # the merit's gradient in P, the durations and the torques
    cdur = cdur + d_objective
    if rms:
        g_rms, rms_vjp = jax.vjp(rms_rows, qd2, tau2, dur)
        mu_rms, a_rms = _weights(lam_rms + rho * g_rms, rho, width)
        c_qd, c_tau, c_dur = rms_vjp(mu_rms)  # d(mu . g_rms)/d(x^2) at the nodes (M, 9, n)
        value = value + _phr(lam_rms, rho, g_rms, width)
        cdur, c_torque = cdur + c_dur, c_torque + 2.0 * tau * c_tau
        cP = cP.at[..., n:2 * n].add(2.0 * P[..., n:2 * n] * c_qd)
    else:
        c_qd = c_tau = jnp.zeros((grid.M, 9, n), dt)
    st_fixed = _states(P, dur, m)

    def peaks(P, tau):
        st = st_fixed._replace(q=P[..., :n], qd=P[..., n:2 * n], u=P[:, 0, 2 * n:])
        return nlp.peak_values(st, tau, limits, robot)

    def local(P, tau):  # the node-separable part of the merit's second-order model, h fixed
        g = peaks(P, tau)
        return (jnp.sum(mu_peak * g + 0.5 * a_peak * (g - g_peak) ** 2)
                + jnp.sum(c_qd * P[..., n:2 * n] ** 2) + jnp.sum(c_tau * tau**2))

    grad_P = jax.grad(local, argnums=0)

    def seeded(e):  # Hessian-vector product in P with the tangent e (3n,) at every node
        return jax.jvp(lambda P: grad_P(P, tau), (P,), (jnp.broadcast_to(e, P.shape),))[1]

    if limits.tool_speed is None:
        # a peak row reads one joint (its position, velocity, acceleration, or the vertex's three), so one
        # product seeding a quantity of every joint at once gives those columns: 3 products, not 3n
        quantity, joint = np.divmod(np.arange(3 * n), n)
        Hcols = jax.lax.map(seeded, jnp.asarray(np.arange(3)[:, None] == quantity, dt))[quantity]
        Hcols = Hcols * jnp.asarray(joint[:, None] == joint, dt)[:, None, None, :]  # (3n, M, 9, 3n)
    else:  # the tool speed reads every joint
        Hcols = jax.lax.map(seeded, jnp.eye(3 * n, dtype=dt))  # (3n, M, 9, 3n)
    cP = cP + jnp.einsum("mjnb,mjn->mjb", J_tau, c_torque)
    # every row reads P or a torque, and a torque row one torque: the curvature in the torques is
    # diagonal, one Hessian-vector product with a tangent of ones
    D = jax.jvp(lambda t: jax.grad(local, argnums=1)(P, t), (tau,), (jnp.ones_like(tau),))[1]
    B = jnp.moveaxis(Hcols, 0, -1) + jnp.einsum("mjna,mjn,mjnb->mjab", J_tau, D, J_tau)
    B = B.reshape(N, m, 9, 3 * n, 3 * n)

    # the node blocks summed over each interval: P_j = T_j S + p_j dh (T_j, p_j from expand)
    T = jax.vmap(lambda h: jax.jacfwd(expand)(jnp.zeros((1, 3 * n), dt), h)[0, :, :, 0])(h)  # (N, 9, 3n, 3n)
    p = jax.vmap(lambda S, h: jax.jvp(lambda h: expand(S, h), (h,), (jnp.ones_like(h),))[1])(S, h)  # (N, m, 9, 3n)
    B_S = jnp.einsum("ijab,imjac,ijcd->imbd", T, B, T)
    Bp = jnp.einsum("imjab,imjb->imja", B, p)
    b_S = jnp.einsum("ijab,imja->imb", T, Bp)
    b_h = jnp.einsum("imja,imja->i", p, Bp)
    dh = Jdur / m  # d h_i / d xi_i (N, size_i)
    JSb = jnp.einsum("imas,ima->is", JS, b_S)
    H_seg = (jnp.einsum("imas,imab,imbt->ist", JS, B_S, JS) + JSb[:, :, None] * dh[:, None, :]
             + dh[:, :, None] * JSb[:, None, :] + b_h[:, None, None] * dh[:, :, None] * dh[:, None, :])

    def from_starts(cS, ch, cdur):  # cotangents (N, m, 3n) of S, (N,) of h and of the durations -> (N, size_i)
        return jnp.einsum("imas,ima->is", JS, cS) + (cdur + ch / m)[:, None] * Jdur

    def to_segments(cP, cdur):  # cotangents (N, m, 9, 3n) of P and (N,) of the durations -> (N, size_i)
        cS, ch = jnp.einsum("ijab,imja->imb", T, cP), jnp.einsum("imja,imja->i", p, cP)  # expand's reverse pass
        return from_starts(cS, ch, cdur)

    # curvature of the state map, weighted by the merit's gradient in P and in the durations. For a
    # fixed duration the node states are linear in the segment's other variables (grid.segment_starts),
    # so only the duration's row and column are nonzero: one Hessian-vector product per segment.
    cP_seg = cP.reshape(N, m, 9, 3 * n)

    def curvature(xi, Wa, Wb, d, c, cd):
        def weighted(z):
            Sz, dz = starts(z, Wa, Wb, d)
            return jnp.sum(c * expand(Sz, dz / m)) + cd * dz

        e0 = jnp.zeros_like(xi).at[0].set(1.0)
        hv = jax.jvp(jax.grad(weighted), (xi,), (e0,))[1]  # the duration's column
        return jnp.outer(hv, e0) + jnp.outer(e0, hv) - hv[0] * jnp.outer(e0, e0)

    H_seg = H_seg + jax.vmap(curvature)(xi, W[:-1], W[1:], d0, cP_seg, cdur)
    size = layout.size

    def from_segments(v):  # (..., N, size_i) entries of each segment's variables -> (..., size), summed
        return jnp.zeros(v.shape[:-2] + (size + 1,), dt).at[..., idx].add(v)[..., :size]

    grad = from_segments(to_segments(cP_seg, cdur))
    k = min(coupled_rows, g_rms.shape[0]) if rms else 0

    def coupled():  # Gauss-Newton term's factor G (k, size): the coupled rows with the largest lam + rho g
        t = lam_rms + rho * g_rms
        rows = _largest(t, k)
        # a row reads one signal, a torque or a velocity of one joint: s, its channel in (torques, velocities)
        torque, joint = jax.vmap(lambda r: C.rms_row_signal(limits, grid.M, r))(rows)
        s = jnp.where(torque, joint, n + joint)
        signals = jnp.concatenate([tau, P[..., n:2 * n]], axis=-1)  # (M, 9, 2n)
        sig = jnp.moveaxis(jnp.take(signals, s, axis=-1), -1, 0)  # (k, M, 9) each row's signal
        rest_of = lambda r: jnp.where(torque, jnp.take(r, joint), 0.0)  # (k,) its value at rest

        def row(x2, dur, r0, r1, r):
            return rms_weight * C.rms_row(limits, jnp.repeat(dur / m, m), x2, r0, r1, temperature, r)

        d_x2, d_dur = jax.vmap(jax.grad(row, argnums=(0, 1)), (0, None, 0, 0, 0))(sig**2, dur, rest_of(rest[0]),
                                                                                rest_of(rest[1]), rows)
        on = jnp.sqrt(a_rms[rows])
        # the rows' gradients in their signals at the nodes, (k, N, m, 9), chained through the signals'
        # Jacobians in the interval start states and lengths (formed once for all rows, each row taking its channel)
        c = (2.0 * sig * d_x2 * on[:, None, None]).reshape(k, N, m, 9)
        J_tau_seg = J_tau.reshape(N, m, 9, n, 3 * n)
        sig_S = jnp.concatenate([jnp.einsum("imjna,ijab->imjnb", J_tau_seg, T),
                                 jnp.broadcast_to(T[:, None, :, n:2 * n], (N, m, 9, n, 3 * n))], axis=3)
        sig_h = jnp.concatenate([jnp.einsum("imjna,imja->imjn", J_tau_seg, p), p[..., n:2 * n]], axis=-1)
        cS = jnp.einsum("kimj,imjkb->kimb", c, jnp.take(sig_S, s, axis=3))
        ch = jnp.einsum("kimj,imjk->ki", c, jnp.take(sig_h, s, axis=3))
        G_seg = jax.vmap(from_starts)(cS, ch, d_dur * on[:, None])
        return from_segments(G_seg)

    G = jnp.zeros((k, size), dt)
    if k:  # zero at rms_weight 0 (the peak-only stage): skipped there
        G = jax.lax.cond(jnp.asarray(rms_weight) != 0, coupled, lambda: G)
    g = jnp.concatenate([g_peak, g_rms]) if rms else g_peak
    return value, grad, linear.BlockHessian(H_seg, G, _pattern(layout)), g


@functools.lru_cache(maxsize=None)
def _pattern(layout: nlp.Layout) -> linear.BlockPattern:
    """The Hessian's blocks: a segment's variables (nlp.Layout.segment_index), its duration and
    accelerations its own, its waypoint velocities shared with its neighbours."""
    return linear.BlockPattern.make(layout.segment_index(), (1, 1 + 2 * layout.n), layout.size)


def _largest(t, k: int, block: int = 32):
    """Indices (k,) of the k largest entries of t (n,), k <= n: lax.top_k over the k blocks of ``block``
    entries with the largest maxima (they hold the k largest entries), a sort of k * block entries instead of n."""
    count = -(-t.shape[0] // block)
    if count <= k:
        return jax.lax.top_k(t, k)[1]
    tb = jnp.pad(t, (0, count * block - t.shape[0]), constant_values=-jnp.inf).reshape(count, block)
    _, blocks = jax.lax.top_k(jnp.max(tb, axis=1), k)
    _, pick = jax.lax.top_k(tb[blocks].ravel(), k)
    return (blocks[:, None] * block + jnp.arange(block)).ravel()[pick]


def _states(P, dur, m) -> nlp.States:
    n = P.shape[-1] // 3
    return nlp.States(P[..., :n], P[..., n:2 * n], P[:, 0, 2 * n:], jnp.repeat(dur / m, m), dur)


def _torques(robot, P):
    """Inverse dynamics at every node (M, 9, n), each node with its own acceleration entry (and its
    segment's payload: robot.payload.torques, as nlp.node_torques)."""
    n = P.shape[-1] // 3
    return _payload.torques(robot, P[..., :n], P[..., n:2 * n], P[..., 2 * n:])


def _torque_jacobian(robot, P):
    """`_torques` (M, 9, n) and their Jacobian in the node states P, (M, 9, n, 3n)."""
    n = P.shape[-1] // 3
    tau, dq, dqd, dqdd = _payload.torque_derivatives(robot, P[..., :n], P[..., n:2 * n], P[..., 2 * n:])
    return tau, jnp.concatenate([dq, dqd, dqdd], axis=-1)
