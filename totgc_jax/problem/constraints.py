"""Peak and continuous (RMS) constraint values of a discretised trajectory.

Every function returns constraint values ``g`` scaled by their limit, feasible
where ``g <= 0`` (see docs/constraint-model.md). Inputs are the knot states
(M+1, n), interval lengths h (M,), accelerations u (M, n) and the node states
of ``grid.node_states`` (M, 9, n).
"""
from __future__ import annotations

import numpy as np
import jax
import jax.numpy as jnp


def _partial_cell_coefficients() -> np.ndarray:
    """(5, 6): w_k(theta) = sum_p C[k, p] theta^p = integral_0^theta of the k-th Lagrange basis
    polynomial on the 5 equispaced nodes 0, 1/4, ..., 1 of a cell (cell length 1)."""
    nodes = np.linspace(0.0, 1.0, 5)
    C = np.zeros((5, 6))
    for k in range(5):
        basis = np.polyfit(nodes, np.eye(5)[k], 4)[::-1]  # ascending powers 0..4
        C[k, 1:] = basis / np.arange(1, 6)
    return C


#: integral over a fraction theta of a cell of its 5-node interpolant (see _partial_cell_coefficients);
#: at theta = 1 these are Boole's weights 7, 32, 12, 32, 7 / 90
PARTIAL_CELL = _partial_cell_coefficients()
#: Boole weights of one cell (5 nodes), times the cell length
_BOOLE = PARTIAL_CELL.sum(axis=1)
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


def cell_squares(x_nodes):
    """x^2 at the 5 nodes of each half interval (cell), (2M, 5, n), from nodes (M, 9, n)."""
    f = x_nodes**2
    return jnp.stack([f[:, 0:5], f[:, 4:9]], axis=1).reshape(-1, 5, x_nodes.shape[-1])


def cell_integrals(h, f_cells):
    """Integral of x^2 over each cell (2M, n) by Boole's rule; f_cells (2M, 5, n) from cell_squares."""
    return jnp.einsum("cjn,j->cn", f_cells, jnp.asarray(_BOOLE, f_cells.dtype)) * jnp.repeat(0.5 * h, 2)[:, None]


def _softclip(x, length, tau):
    """Smooth clip(x, 0, length): softplus_tau(x) - softplus_tau(x - length)."""
    return tau * (jax.nn.softplus(x / tau) - jax.nn.softplus((x - length) / tau))


def window_mean_squares(h, f_cells, rest_start, rest_end, w, temperature):
    """Mean of x^2 over the windows of length w that start or end at a node.

    h (M,) interval lengths; f_cells (2M, 5, n) x^2 at the nodes of every cell;
    rest_start / rest_end (n,) the value of x at rest before 0 and after T. Returns
    (2 (8M+1), n): windows starting at each of the 8M+1 nodes, then those ending there.
    The integral up to a free window edge t sums, over the cells around t, the
    integral of each cell's 5-node interpolant of x^2 over its smoothed overlap with
    [., t] (temperature x the mean cell length; temperature 0 gives the exact overlap).
    """
    dt = h.dtype
    n = f_cells.shape[-1]
    L = jnp.repeat(0.5 * h, 2)  # (2M,) cell lengths
    T = jnp.sum(h)
    # rest cells of length w + T before 0 and after T make every edge in [-w, T + w] interior
    pad = w + T
    L_ext = jnp.concatenate([pad[None], L, pad[None]])
    f_ext = jnp.concatenate([jnp.broadcast_to(rest_start**2, (1, 5, n)), f_cells,
                             jnp.broadcast_to(rest_end**2, (1, 5, n))])
    I_ext = jnp.einsum("cjn,j->cn", f_ext, jnp.asarray(_BOOLE, dt)) * L_ext[:, None]
    b_ext = jnp.concatenate([jnp.zeros(1, dt), jnp.cumsum(L_ext)]) - pad  # boundaries, b_ext[1] = 0
    F_ext = jnp.concatenate([jnp.zeros((1, n), dt), jnp.cumsum(I_ext, axis=0)])
    tau = jnp.maximum(temperature, 1e-12) * T / L.shape[0]
    coeffs = jnp.asarray(PARTIAL_CELL, dt)  # (5, 6)

    def weights(theta):  # (...,) overlap fractions -> (..., 5) partial-cell weights, Horner in theta
        out = jnp.zeros(theta.shape + (5,), dt)
        for p in range(5, 0, -1):
            out = (out + coeffs[:, p]) * theta[..., None]
        return out

    # the nodes: times (8M+1,) and exact cumulative integrals (8M+1, n)
    quarter = jnp.arange(4, dtype=dt) / 4.0
    t_nodes = jnp.append((b_ext[1:-2, None] + quarter * L[:, None]).ravel(), T)
    F_nodes = F_ext[1:-2, None] + L[:, None, None] * jnp.einsum("kj,cjn->ckn", weights(quarter), f_cells)
    F_nodes = jnp.concatenate([F_nodes.reshape(-1, n), F_ext[-2][None]])

    def F_at(t):  # (Q,) times -> (Q, n) cumulative integral
        j = jnp.clip(jnp.searchsorted(b_ext, t) - 1, 0, L_ext.shape[0] - 1)
        band = jnp.clip(j[:, None] + jnp.arange(-_BAND, _BAND + 1), 0, L_ext.shape[0] - 1)  # (Q, 2B+1)
        first = band[:, 0]
        unique = jnp.concatenate([jnp.ones_like(band[:, :1], bool), band[:, 1:] != band[:, :-1]], axis=1)
        Lb = L_ext[band]
        theta = _softclip(t[:, None] - b_ext[band], Lb, tau) / Lb * unique  # (Q, 2B+1) overlap fraction
        return F_ext[first] + jnp.einsum("qb,qbj,qbjn->qn", Lb, weights(theta), f_ext[band])

    F_after = F_at(t_nodes + w)
    F_before = F_at(t_nodes - w)
    return jnp.concatenate([F_after - F_nodes, F_nodes - F_before]) / w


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
        f_cells = cell_squares(x_nodes)
        I = cell_integrals(h, f_cells)
        for key, lim in rms.items():
            lim2 = jnp.asarray(lim, dt) ** 2
            if key == "whole":
                ms = jnp.sum(I, axis=0)[None] / T
            else:
                ms = window_mean_squares(h, f_cells, rest0, restN, jnp.asarray(float(key), dt), temperature)
            out.append((ms / lim2 - 1.0).ravel())
    return jnp.concatenate(out) if out else jnp.zeros(0, dt)
