"""Peak and continuous (RMS) constraint values of a discretised trajectory.

Every function returns constraint values ``g`` scaled by their limit, feasible
where ``g <= 0`` (see docs/constraint-model.md). Inputs are interval lengths h (M,),
accelerations u (M, n) and the states at the 9 nodes of every interval (M, 9, n,
``grid.interval_nodes``).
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


def peak_constraints(limits, q_nodes, q_vertex, qd_knots, u, tau_nodes):
    """Position at every node and at each interval's parabola vertex (``grid.vertex_positions``, (M, n)),
    torque at every node, velocity at every knot, acceleration per interval."""
    dt = u.dtype
    lo, hi = jnp.asarray(limits.position_lower, dt), jnp.asarray(limits.position_upper, dt)
    mid, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
    return jnp.concatenate([
        _two_sided(q_nodes - mid, half),
        _two_sided(q_vertex - mid, half),
        _two_sided(qd_knots, jnp.asarray(limits.velocity_peak, dt)),
        _two_sided(u, jnp.asarray(limits.acceleration_peak, dt)),
        _two_sided(tau_nodes, jnp.asarray(limits.torque_peak, dt)),
    ])


def cells(f_nodes):
    """Values at the 5 nodes of each half interval (cell), (2M, 5, n), from the 9 nodes of each interval (M, 9, n)."""
    return jnp.stack([f_nodes[:, 0:5], f_nodes[:, 4:9]], axis=1).reshape(-1, 5, f_nodes.shape[-1])


def cell_integrals(h, f_cells):
    """Integral of x^2 over each cell (2M, n) by Boole's rule; f_cells (2M, 5, n): x^2 at the cells' nodes (``cells``)."""
    return jnp.einsum("cjn,j->cn", f_cells, jnp.asarray(_BOOLE, f_cells.dtype)) * jnp.repeat(0.5 * h, 2)[:, None]


def _softclip(x, length, tau):
    """Smooth clip(x, 0, length): softplus_tau(x) - softplus_tau(x - length)."""
    return tau * (jax.nn.softplus(x / tau) - jax.nn.softplus((x - length) / tau))


def _partial_integrals(A, theta):
    """sum_p A[..., p, :] theta^(p+1) (Horner): the integral of x^2 over the first fraction theta (...)
    of cells with power coefficients A (..., 5, n)."""
    out = A[..., 4, :]
    for p in range(3, -1, -1):
        out = out * theta[..., None] + A[..., p, :]
    return out * theta[..., None]


def _cumulative(h, f_cells, rest_start, rest_end, w, temperature):
    """What every window edge needs: the extended cells (lengths L_ext, power coefficients A,
    boundaries b_ext, cumulative integrals F_ext at the boundaries), the overlap temperature tau (s),
    and the node times t_nodes (8M+1,) with their exact cumulative integrals F_nodes (8M+1, n)."""
    dt = h.dtype
    n = f_cells.shape[-1]
    L = jnp.repeat(0.5 * h, 2)  # (2M,) cell lengths
    T = jnp.sum(h)
    # rest cells of length w + T before 0 and after T make every edge in [-w, T + w] interior;
    # _BAND empty cells (unit length, no integral) beyond them keep every band of cells in range
    pad = w + T
    empty_L, empty_f = jnp.ones(_BAND, dt), jnp.zeros((_BAND, 5, n), dt)
    L_ext = jnp.concatenate([empty_L, pad[None], L, pad[None], empty_L])
    f_ext = jnp.concatenate([empty_f, jnp.broadcast_to(rest_start**2, (1, 5, n)), f_cells,
                             jnp.broadcast_to(rest_end**2, (1, 5, n)), empty_f])
    # integral over the first fraction theta of cell c: sum_p A[c, p] theta^(p+1)
    A = jnp.einsum("kp,ckn->cpn", jnp.asarray(PARTIAL_CELL[:, 1:], dt), f_ext) * L_ext[:, None, None]
    b_ext = jnp.concatenate([jnp.zeros(1, dt), jnp.cumsum(L_ext)]) - (pad + _BAND)  # boundaries, 0 at the motion's
    F_ext = jnp.concatenate([jnp.zeros((1, n), dt), jnp.cumsum(jnp.sum(A, axis=1), axis=0)])  # cumulative there
    tau = jnp.maximum(temperature, 1e-12) * T / L.shape[0]
    # the nodes (4 per cell of the motion, and T): times and exact cumulative integrals (8M+1, n)
    motion = slice(_BAND + 1, _BAND + 1 + L.shape[0])
    quarter = jnp.arange(4, dtype=dt) / 4.0
    t_nodes = jnp.append((b_ext[motion, None] + quarter * L[:, None]).ravel(), T)
    F_nodes = F_ext[motion, None] + _partial_integrals(A[motion, None], jnp.broadcast_to(quarter, (L.shape[0], 4)))
    F_nodes = jnp.concatenate([F_nodes.reshape(-1, n), F_ext[motion.stop][None]])
    return L_ext, A, b_ext, F_ext, tau, t_nodes, F_nodes


def _cumulative_at(t, L_ext, A, b_ext, F_ext, tau):
    """Smoothed cumulative integral (k, n) up to the free window edges t (k,): every cell before the
    band around the located cell j in full, the band's 2 _BAND + 1 cells over their smoothed overlaps."""
    j = jnp.searchsorted(b_ext, t) - 1
    c = j[:, None] + jnp.arange(-_BAND, _BAND + 1)  # (k, 2 _BAND + 1) the band's cells
    theta = _softclip(t[:, None] - b_ext[c], L_ext[c], tau) / L_ext[c]
    return F_ext[j - _BAND] + jnp.sum(_partial_integrals(A[c], theta), axis=1)


def window_mean_squares(h, f_cells, rest_start, rest_end, w, temperature):
    """Mean of x^2 over the windows of length w that start or end at a node.

    h (M,) interval lengths; f_cells (2M, 5, n) x^2 at the nodes of every cell (n signals:
    joints, or the joints of several quantities side by side); rest_start / rest_end (n,) the
    value of x at rest before 0 and after T. Returns (2 (8M+1), n): windows starting at each of
    the 8M+1 nodes, then those ending there. The integral up to a free window edge t sums, over
    the cells around t, the integral of each cell's 5-node interpolant of x^2 over its smoothed
    overlap with [., t] (temperature x the mean cell length; temperature 0 gives the exact overlap).
    """
    L_ext, A, b_ext, F_ext, tau, t_nodes, F_nodes = _cumulative(h, f_cells, rest_start, rest_end, w, temperature)
    F = _cumulative_at(jnp.concatenate([t_nodes + w, t_nodes - w]), L_ext, A, b_ext, F_ext, tau)
    after, before = jnp.split(F, 2)
    return jnp.concatenate([after - F_nodes, F_nodes - before]) / w


def window_mean_square(h, f_cells, rest_start, rest_end, w, temperature, e):
    """Row e (0 <= e < 2 (8M+1)) of :func:`window_mean_squares`, (n,): the window starting at node e,
    or ending at node e - (8M+1). Its cost grows with the number of cells only, not of windows."""
    L_ext, A, b_ext, F_ext, tau, t_nodes, F_nodes = _cumulative(h, f_cells, rest_start, rest_end, w, temperature)
    count = t_nodes.shape[0]
    start = e < count
    k = jnp.where(start, e, e - count)
    F = _cumulative_at((t_nodes[k] + jnp.where(start, w, -w))[None], L_ext, A, b_ext, F_ext, tau)[0]
    return jnp.where(start, F - F_nodes[k], F_nodes[k] - F) / w


def _rms_blocks(limits, M: int, n: int):
    """The row blocks of :func:`rms_constraints` in order: (signal 0 velocity / 1 torque, key, limits, first row, rows)."""
    blocks, first = [], 0
    for i, rms in enumerate((limits.velocity_rms, limits.torque_rms)):
        for key, lim in (rms or {}).items():
            count = n if key == "whole" else 2 * (8 * M + 1) * n
            blocks.append((i, key, lim, first, count))
            first += count
    return blocks


def _row_block(blocks, n: int, r):
    """(block b, row within it, whole-motion?, joint, torque?) of row r of :func:`rms_constraints` (its
    blocks `_rms_blocks`), by table lookups, not branches, so that a batch of rows (vmap) looks up each its own."""
    b = sum((r >= blk[3]).astype(int) for blk in blocks[1:]) if len(blocks) > 1 else 0
    local = r - jnp.asarray([blk[3] for blk in blocks])[b]
    whole = jnp.asarray([blk[1] == "whole" for blk in blocks])[b]
    torque = jnp.asarray([blk[0] == 1 for blk in blocks])[b]
    return b, local, whole, jnp.where(whole, local, local % n), torque


def rms_row_signal(limits, M: int, r):
    """(torque?, joint) of the signal that row r of :func:`rms_constraints` reads (M intervals)."""
    _, _, _, j, torque = _row_block(_rms_blocks(limits, M, limits.n), limits.n, r)
    return torque, j


def rms_row(limits, h, x2_nodes, rest_start, rest_end, temperature, r):
    """Row r of :func:`rms_constraints`, from the one signal it reads (:func:`rms_row_signal`): x2_nodes
    (M, 9) its square at the nodes, rest_start / rest_end its value at rest before 0 and after T (0 for
    a velocity). Its gradient costs a pass over the cells of that signal, not over every window."""
    dt, M, n = h.dtype, h.shape[0], limits.n
    blocks = _rms_blocks(limits, M, n)
    b, local, whole, j, _ = _row_block(blocks, n, r)
    f = cells(x2_nodes[..., None])  # (2M, 5, 1)
    lim = jnp.take(jnp.stack([jnp.broadcast_to(jnp.asarray(blk[2], dt), (n,)) for blk in blocks]), b * n + j)
    ms = jnp.sum(cell_integrals(h, f)) / jnp.sum(h)
    windows = [float(blk[1]) for blk in blocks if blk[1] != "whole"]
    if windows:
        w = jnp.asarray([float(blk[1]) if blk[1] != "whole" else windows[0] for blk in blocks], dt)[b]
        rest = lambda x: jnp.reshape(x, (1,)).astype(dt)
        ms_w = window_mean_square(h, f, rest(rest_start), rest(rest_end), w, temperature, local // n)[0]
        ms = jnp.where(whole, ms, ms_w)
    return ms / lim**2 - 1.0


def rms_constraints(limits, h, qd2_nodes, tau2_nodes, tau_rest_start, tau_rest_end, temperature):
    """Whole-trajectory and window RMS constraints for velocity and torque, flattened.

    qd2_nodes, tau2_nodes (M, 9, n): squared velocity and torque at the nodes; tau_rest_start /
    tau_rest_end (n,): the torque at rest before 0 and after T. Velocity and torque windows of
    the same length are evaluated together (their joints side by side: the windows' cells and
    overlaps depend only on h).
    """
    dt = h.dtype
    T = jnp.sum(h)
    zero = jnp.zeros_like(tau_rest_start)
    # (limits by key, x^2 at the nodes of every cell, x at rest before 0, after T)
    signals = [(rms, cells(f), rest0, restN) for rms, f, rest0, restN in (
        (limits.velocity_rms, qd2_nodes, zero, zero),
        (limits.torque_rms, tau2_nodes, tau_rest_start, tau_rest_end),
    ) if rms]
    windows = {}  # (signal, key) -> mean squares (2 (8M+1), n)
    for key in sorted({key for rms, *_ in signals for key in rms if key != "whole"}):
        group = [i for i, s in enumerate(signals) if key in s[0]]
        f_cells, rest0, restN = (jnp.concatenate([signals[i][k] for i in group], axis=-1) for k in (1, 2, 3))
        ms = window_mean_squares(h, f_cells, rest0, restN, jnp.asarray(float(key), dt), temperature)
        windows.update(zip([(i, key) for i in group], jnp.split(ms, len(group), axis=-1)))
    out = []
    for i, (rms, f_cells, _, _) in enumerate(signals):
        for key, lim in rms.items():
            ms = jnp.sum(cell_integrals(h, f_cells), axis=0)[None] / T if key == "whole" else windows[i, key]
            out.append((ms / jnp.asarray(lim, dt) ** 2 - 1.0).ravel())
    return jnp.concatenate(out) if out else jnp.zeros(0, dt)
