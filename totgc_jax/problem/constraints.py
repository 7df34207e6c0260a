"""Peak and continuous (RMS) constraint values of a discretised trajectory.

Every function returns constraint values ``g`` scaled by their limit, feasible
where ``g <= 0`` (see docs/constraint-model.md). Inputs are the knot states
(M+1, n), interval lengths h (M,), accelerations u (M, n) and the node states
of ``grid.node_states`` (M, 9, n).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

#: Boole weights of one cell (5 nodes), times the cell length / 90
_BOOLE = jnp.array([7.0, 32.0, 12.0, 32.0, 7.0]) / 90.0
#: cells on each side of the located one that the smoothed overlap evaluates
_BAND = 3


def _two_sided(x, peak):
    """|x| <= peak as two linear constraints x/peak - 1, -x/peak - 1, flattened."""
    r = x / peak
    return jnp.concatenate([(r - 1.0).ravel(), (-r - 1.0).ravel()])


def peak_constraints(limits, q_nodes, qd_knots, u, tau_nodes):
    """Position and torque at every node, velocity at every knot, acceleration per interval."""
    dt = u.dtype
    lo, hi = jnp.asarray(limits.position_lower, dt), jnp.asarray(limits.position_upper, dt)
    mid, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
    return jnp.concatenate([
        _two_sided(q_nodes - mid, half),
        _two_sided(qd_knots, jnp.asarray(limits.velocity_peak, dt)),
        _two_sided(u, jnp.asarray(limits.acceleration_peak, dt)),
        _two_sided(tau_nodes, jnp.asarray(limits.torque_peak, dt)),
    ])


def cell_integrals(h, x_nodes):
    """Integral of x^2 over each half interval, (2M, n), from nodes (M, 9, n) by Boole's rule."""
    f = x_nodes**2
    cells = jnp.stack([f[:, 0:5], f[:, 4:9]], axis=1)  # (M, 2, 5, n)
    I = jnp.einsum("mcjn,j->mcn", cells, _BOOLE.astype(f.dtype)) * (0.5 * h)[:, None, None]
    return I.reshape(-1, x_nodes.shape[-1])


def _softclip(x, length, tau):
    """Smooth clip(x, 0, length): softplus_tau(x) - softplus_tau(x - length)."""
    return tau * (jax.nn.softplus(x / tau) - jax.nn.softplus((x - length) / tau))


def window_mean_squares(h, I, rest_start, rest_end, w, temperature):
    """Mean of x^2 over the windows of length w that start or end at a cell boundary.

    h (M,) interval lengths; I (2M, n) cell integrals; rest_start / rest_end (n,)
    the value of x at rest before 0 and after T. Returns (2 (2M+1), n).
    The integral up to a free window edge is the sum of each cell's density times
    its smoothed overlap with the window (temperature x the mean cell length;
    temperature 0 gives the exact piecewise-linear interpolation).
    """
    dt = h.dtype
    L = jnp.repeat(0.5 * h, 2)  # (2M,) cell lengths
    T = jnp.sum(h)
    # rest cells of length w + T before 0 and after T make every edge in [-w, T + w] interior
    pad = w + T
    L_ext = jnp.concatenate([pad[None], L, pad[None]])
    I_ext = jnp.concatenate([(rest_start**2 * pad)[None], I, (rest_end**2 * pad)[None]])
    b_ext = jnp.concatenate([jnp.zeros(1, dt), jnp.cumsum(L_ext)]) - pad  # boundaries, b_ext[1] = 0
    F_ext = jnp.concatenate([jnp.zeros((1, I.shape[1]), dt), jnp.cumsum(I_ext, axis=0)])
    rho = I_ext / L_ext[:, None]
    bounds = b_ext[1:-1]  # (2M+1,) the real cell boundaries 0 .. T
    F_b = F_ext[1:-1]
    tau = jnp.maximum(temperature, 1e-12) * T / L.shape[0]

    def F_at(t):  # (Q,) times -> (Q, n) cumulative integral
        j = jnp.clip(jnp.searchsorted(b_ext, t) - 1, 0, L_ext.shape[0] - 1)
        band = jnp.clip(j[:, None] + jnp.arange(-_BAND, _BAND + 1), 0, L_ext.shape[0] - 1)  # (Q, 2B+1)
        first = band[:, 0]
        unique = jnp.concatenate([jnp.ones_like(band[:, :1], bool), band[:, 1:] != band[:, :-1]], axis=1)
        ov = _softclip(t[:, None] - b_ext[band], L_ext[band], tau) * unique  # (Q, 2B+1)
        return F_ext[first] + jnp.einsum("qb,qbn->qn", ov, rho[band])

    F_after = F_at(bounds + w)
    F_before = F_at(bounds - w)
    return jnp.concatenate([F_after - F_b, F_b - F_before]) / w


def rms_constraints(limits, h, qd_nodes, tau_nodes, tau_rest_start, tau_rest_end, temperature):
    """Whole-trajectory and window RMS constraints for velocity and torque, flattened."""
    dt = h.dtype
    T = jnp.sum(h)
    out = []
    for rms, x_nodes, rest0, restN in (
        (limits.velocity_rms, qd_nodes, jnp.zeros_like(tau_rest_start), jnp.zeros_like(tau_rest_end)),
        (limits.torque_rms, tau_nodes, tau_rest_start, tau_rest_end),
    ):
        if not rms:
            continue
        I = cell_integrals(h, x_nodes)
        for key, lim in rms.items():
            lim2 = jnp.asarray(lim, dt) ** 2
            if key == "whole":
                ms = jnp.sum(I, axis=0)[None] / T
            else:
                ms = window_mean_squares(h, I, rest0, restN, jnp.asarray(float(key), dt), temperature)
            out.append((ms / lim2 - 1.0).ravel())
    return jnp.concatenate(out) if out else jnp.zeros(0, dt)
