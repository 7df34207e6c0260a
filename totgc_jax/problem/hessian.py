"""Gradient and structured generalised Hessian of the augmented-Lagrangian merit of one path.

The merit (PHR form, solver/alm.py) of multipliers lam (m,) and penalty rho is

    phi(x) = f(x) + 1/(2 rho) sum_r ( p(lam_r + rho g_r(x))^2 - lam_r^2 ),

p = max(0, .) or its smooth version (alm.positive_part). Its (generalised) Hessian is built from the
problem's structure instead of dense AD:

- *The node states are segment-local.* The positions, velocities and accelerations P (M, 9, 3n)
  at the nodes of segment i depend only on that segment's variables xi_i (nlp.segment_variables,
  1 + 2n + m n of them): one small forward Jacobian per segment, J_i = dP_i/dxi_i.
- *The peak rows are node-local.* Every peak row reads one node (torque, position at every node;
  velocity, acceleration and parabola vertex at an interval's first node), so their part of the
  Hessian in P is block diagonal: 3n x 3n per node, all obtained from 3n Hessian-vector products
  whose tangent seeds the same component at every node at once (compressed AD). The RMS rows'
  multiplier-weighted curvature is node-local too: they are linear in x^2 at the nodes (x the
  velocity or torque), so sum_r mu_r grad^2 g_r = sum_nodes c (2 grad x grad x^T + 2 x grad^2 x)
  with weights c = d(mu . g_rms)/d(x^2), one reverse pass (each node weighted by the multipliers of
  the windows that cover it); those terms join the node blocks.
- *The curvature of the state map* weighted by the merit's gradient in P: P is linear in a
  segment's other variables for a fixed duration, so one Hessian-vector product per segment (the
  duration's row and column).
- *The coupled rows* (whole-motion and window RMS) add the Gauss-Newton term
  sum_r a_r grad g_r grad g_r^T (a_r the merit's second derivative in g_r): the ``coupled_rows``
  largest, their gradients by one reverse pass each through that row alone (constraints.rms_row),
  chained through the node Jacobians of the torque.

- *The RMS rows' curvature in the durations* (the window edges and the cells' lengths move with
  them), multiplier-weighted: N tangents of their gradient.

Left out: the Gauss-Newton term of coupled rows beyond the ``coupled_rows`` largest, and
the vertex rows' second derivatives in the interval lengths.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from ..robot import payload as _payload
from ..solver import alm
from . import constraints as C
from . import nlp

#: coupled (RMS) rows whose Gauss-Newton term enters the Hessian, the largest lam + rho g first
COUPLED_ROWS = 64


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
                      width=0.0):
    """Value, gradient (size,) and Hessian (size, size) of the merit at x, max(0, .) smoothed over
    ``width`` (in g, alm.positive_part; the number 0: the PHR merit and its generalised Hessian)."""
    n, grid = layout.n, layout.grid
    m, N = grid.m, grid.N
    dt = x.dtype
    idx = layout.segment_index()

    def segment(xi, Wa, Wb, d):
        qn, qdn, u, duration = nlp.segment_states(layout, xi, Wa, Wb, d, limits)
        return jnp.concatenate([qn, qdn, jnp.broadcast_to(u[:, None], qn.shape)], axis=-1), duration

    def with_jacobian(xi, Wa, Wb, d):
        return segment(xi, Wa, Wb, d), jax.jacfwd(segment)(xi, Wa, Wb, d)

    xi = nlp.segment_variables(layout, x)
    (P, dur), (JP, Jdur) = jax.vmap(with_jacobian)(xi, W[:-1], W[1:], d0)  # JP (N, m, 9, 3n, S)
    P = P.reshape(grid.M, 9, 3 * n)
    rest = nlp.rest_torques(robot, W)
    n_peak = jax.eval_shape(lambda: nlp.peak_values(_states(P, dur, m), _torques(robot, P), limits, robot)).shape[0]
    lam_peak, lam_rms = lam[:n_peak], lam[n_peak:]
    rms = nlp.has_rms(limits)

    def rms_rows(qd2, tau2, dur):
        return nlp.rms_values(_states(P, dur, m), qd2, tau2, rest, limits, temperature)

    def merit(P, dur):
        st, tau = _states(P, dur, m), _torques(robot, P)
        value = nlp.objective_of_durations(dur, d0) + _phr(lam_peak, rho, nlp.peak_values(st, tau, limits, robot), width)
        if rms:
            value = value + _phr(lam_rms, rho, rms_rows(P[..., n:2 * n] ** 2, tau**2, dur), width)
        return value

    value, (cP, cdur) = jax.value_and_grad(merit, argnums=(0, 1))(P, dur)
    value = value - jnp.sum(lam**2) / (2.0 * rho)
    tau = _torques(robot, P)
    qd2, tau2 = P[..., n:2 * n] ** 2, tau**2
    if rms:
        g_rms, rms_vjp = jax.vjp(rms_rows, qd2, tau2, dur)
        mu_rms, a_rms = _weights(lam_rms + rho * g_rms, rho, width)
        c_qd, c_tau, _ = rms_vjp(mu_rms)  # d(mu . g_rms)/d(x^2) at the nodes (M, 9, n)
    else:
        c_qd = c_tau = jnp.zeros((grid.M, 9, n), dt)
    st_fixed = _states(P, dur, m)

    def peaks(P):
        st = st_fixed._replace(q=P[..., :n], qd=P[..., n:2 * n], u=P[:, 0, 2 * n:])
        return nlp.peak_values(st, _torques(robot, P), limits, robot)

    g_peak = peaks(P)
    t_peak = lam_peak + rho * g_peak
    mu_peak, a_peak = _weights(t_peak, rho, width)

    def local(P):  # the node-separable part of the merit's second-order model, h fixed
        g = peaks(P)
        tau = _torques(robot, P)
        return (jnp.sum(mu_peak * g + 0.5 * a_peak * (g - g_peak) ** 2)
                + jnp.sum(c_qd * P[..., n:2 * n] ** 2) + jnp.sum(c_tau * tau**2))

    grad_local = jax.grad(local)

    def seeded(k):  # Hessian-vector product and torque tangent with component k seeded at every node
        e = jnp.zeros_like(P).at[..., k].set(1.0)
        _, (Hk, Jk) = jax.jvp(lambda P: (grad_local(P), _torques(robot, P)), (P,), (e,))
        return Hk, Jk

    Hcols, Jcols = jax.lax.map(seeded, jnp.arange(3 * n))  # (3n, M, 9, 3n), (3n, M, 9, n)
    B = jnp.moveaxis(Hcols, 0, -1).reshape(N, m, 9, 3 * n, 3 * n)
    J_tau = jnp.moveaxis(Jcols, 0, -1)  # (M, 9, n, 3n)
    H_seg = jnp.einsum("imjas,imjab,imjbt->ist", JP, B, JP)

    # curvature of the state map, weighted by the merit's gradient in P and in the durations. For a
    # fixed duration the node states are linear in the segment's other variables (grid.segment_nodes),
    # so only the duration's row and column are nonzero: one Hessian-vector product per segment.
    cP_seg = cP.reshape(N, m, 9, 3 * n)

    def curvature(xi, Wa, Wb, d, c, cd):
        def weighted(z):
            Pz, dz = segment(z, Wa, Wb, d)
            return jnp.sum(c * Pz) + cd * dz

        e0 = jnp.zeros_like(xi).at[0].set(1.0)
        h = jax.jvp(jax.grad(weighted), (xi,), (e0,))[1]  # the duration's column
        return jnp.outer(h, e0) + jnp.outer(e0, h) - h[0] * jnp.outer(e0, e0)

    H_seg = H_seg + jax.vmap(curvature)(xi, W[:-1], W[1:], d0, cP_seg, cdur)
    grad_seg = jnp.einsum("imja,imjas->is", cP_seg, JP) + cdur[:, None] * Jdur
    size = layout.size
    grad = jnp.zeros(size + 1, dt).at[idx].add(grad_seg)[:size]
    H = jnp.zeros((size + 1, size + 1), dt).at[idx[:, :, None], idx[:, None, :]].add(H_seg)
    if rms:
        def to_variables(d_qd2, d_tau2, d_dur):  # cotangents (k, ...) of the squares and durations -> (k, size + 1)
            a = jnp.einsum("kmjn,mjnb->kmjb", 2.0 * tau * d_tau2, J_tau)  # (k, M, 9, 3n)
            a = a.at[..., n:2 * n].add(2.0 * P[..., n:2 * n] * d_qd2).reshape(-1, N, m, 9, 3 * n)
            G = jnp.einsum("kimjb,imjbs->kis", a, JP) + d_dur[..., None] * Jdur
            return jnp.zeros((G.shape[0], size + 1), dt).at[:, idx].add(G)

        # the multiplier-weighted curvature of the RMS rows in the durations, exact: N tangents
        rms_grad = jax.grad(lambda qd2, tau2, dur: jnp.dot(mu_rms, rms_rows(qd2, tau2, dur)), argnums=(0, 1, 2))
        eye = jnp.eye(N, dtype=dt)
        zero = jnp.zeros_like(qd2)
        _, (x_qd2, x_tau2, x_dur) = jax.vmap(lambda e: jax.jvp(rms_grad, (qd2, tau2, dur), (zero, zero, e)))(eye)
        s_dir = jnp.zeros((N, size + 1), dt).at[jnp.arange(N), idx[:, 0]].set(Jdur[:, 0])  # d dur_i / dx
        cross = to_variables(x_qd2, x_tau2, jnp.zeros_like(x_dur))
        H = H + s_dir.T @ cross + cross.T @ s_dir + s_dir.T @ x_dur @ s_dir
        if coupled_rows > 0:  # Gauss-Newton term of the coupled rows with the largest lam + rho g
            t = lam_rms + rho * g_rms
            k = min(coupled_rows, t.shape[0])
            _, rows = jax.lax.top_k(t, k)
            row = lambda qd2, tau2, dur, r: C.rms_row(limits, jnp.repeat(dur / m, m), qd2, tau2, rest[0], rest[1],
                                                      temperature, r)
            d_qd2, d_tau2, d_dur = jax.vmap(jax.grad(row, argnums=(0, 1, 2)), (None, None, None, 0))(qd2, tau2, dur, rows)
            on = jnp.sqrt(a_rms[rows])
            G = to_variables(d_qd2 * on[:, None, None, None], d_tau2 * on[:, None, None, None], d_dur * on[:, None])
            H = H + G.T @ G
    return value, grad, H[:size, :size]


def _states(P, dur, m) -> nlp.States:
    n = P.shape[-1] // 3
    return nlp.States(P[..., :n], P[..., n:2 * n], P[:, 0, 2 * n:], jnp.repeat(dur / m, m), dur)


def _torques(robot, P):
    """Inverse dynamics at every node (M, 9, n), each node with its own acceleration entry (and its
    segment's payload: robot.payload.torques, as nlp.node_torques)."""
    n = P.shape[-1] // 3
    return _payload.torques(robot, P[..., :n], P[..., n:2 * n], P[..., 2 * n:])
