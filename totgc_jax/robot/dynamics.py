"""Rigid-body dynamics of a `Robot` in JAX.

All functions are pure and jit-compiled at this boundary, accept any leading
batch shape ``(..., n)``, compute in the dtype of their inputs (float32 or
float64) and are vmap- and grad-able. Conventions are Pinocchio's: joint frames, spatial quantities
expressed in the local joint frame, ``tau = rnea(q, qd, qdd)``.

The same Newton-Euler code runs on NumPy arrays in `inverse_dynamics64`, the float64
torque of the certifier, of trajectories and of the rest checks: nothing to compile (3-4 s of
CPU per batch shape on a 2-core CPU).
"""
from __future__ import annotations

import functools
from typing import Union

import jax
import jax.numpy as jnp
import numpy as np

from .model import PRISMATIC, Robot


def _mv(xp, R, v):
    """R @ v for (..., 3, 3) x (..., 3); xp: the array module (jax.numpy or numpy)."""
    return xp.einsum("...ij,...j->...i", R, v)


def _mtv(xp, R, v):
    """R.T @ v for (..., 3, 3) x (..., 3)."""
    return xp.einsum("...ji,...j->...i", R, v)


def _cross(xp, a, b):
    """a x b over the last axis (3), broadcast: ``jnp.cross`` under JAX; under NumPy the products
    written out (np.cross moves axes around every call: 3x slower on the certifier's node arrays)."""
    if xp is not np:
        return xp.cross(a, b)
    a0, a1, a2, b0, b1, b2 = a[..., 0], a[..., 1], a[..., 2], b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def _axis_rotation(xp, axis, angle):
    """Rotation matrix about unit ``axis`` (3,) by ``angle`` (...,) (Rodrigues)."""
    c, s = xp.cos(angle)[..., None, None], xp.sin(angle)[..., None, None]
    x, y, z = axis
    K = xp.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]], dtype=axis.dtype)
    return xp.eye(3, dtype=axis.dtype) * c + s * K + (1.0 - c) * xp.outer(axis, axis)


def _joint_pose(xp, R0, p0, a, revolute, q):
    """Pose (R (..., 3, 3), p (..., 3)) of a joint's frame in its parent's at joint position q (...,):
    placement (R0, p0) then a rotation about (revolute 1.0) or a translation along (0.0) axis a."""
    return R0 @ _axis_rotation(xp, a, q * revolute), p0 + _mv(xp, R0, a * (q * (1.0 - revolute))[..., None])


def _joint_transforms(xp, robot: Robot, q):
    """Per joint: pose (R, p) of joint i's frame in its parent's frame at configuration q."""
    R0, p0, a, revolute = _joint_parameters(xp, robot, q.dtype)[:4]
    return [_joint_pose(xp, R0[i], p0[i], a[i], revolute[i], q[..., i]) for i in range(robot.n)]


def _check(robot: Robot, *arrays):
    arrays = jnp.broadcast_arrays(*[jnp.asarray(x) for x in arrays])
    dt = jnp.result_type(*arrays)
    if not jnp.issubdtype(dt, jnp.floating):
        dt = jnp.result_type(float)
    if arrays[0].shape[-1:] != (robot.n,):
        raise ValueError(f"expected joint arrays of shape (..., {robot.n}) for {robot.name}, got {arrays[0].shape}")
    return [x.astype(dt) for x in arrays]


@functools.partial(jax.jit, static_argnames="gravity")
def inverse_dynamics(robot: Robot, q, qd, qdd, gravity: bool = True):
    """Recursive Newton-Euler: joint torques (..., n) in N m (N for prismatic joints).

    q (rad), qd (rad/s), qdd (rad/s^2) broadcast to (..., n). ``gravity=False``
    drops the gravity term (then ``tau = M qdd + C qd``).
    """
    return _rnea(jnp, robot, *_check(robot, q, qd, qdd), gravity)


def inverse_dynamics64(robot: Robot, q, qd, qdd) -> np.ndarray:
    """`inverse_dynamics` in float64 NumPy (..., n), N m: the same algorithm, nothing compiled."""
    q, qd, qdd = np.broadcast_arrays(*[np.asarray(x, dtype=np.float64) for x in (q, qd, qdd)])
    if q.shape[-1:] != (robot.n,):
        raise ValueError(f"expected joint arrays of shape (..., {robot.n}) for {robot.name}, got {q.shape}")
    return _rnea(np, robot, q, qd, qdd, True)


def _joint_parameters(xp, robot: Robot, dt):
    """Per-joint constants stacked over the joints: placement (n, 3, 3), (n, 3), axis (n, 3), revolute
    (n,) 1.0 or 0.0 (prismatic), mass (n,), centre of mass (n, 3), inertia at the centre of mass
    (n, 3, 3). The inertial ones may be traced (a payload's, robot/payload.py)."""
    revolute = xp.asarray([0.0 if k == PRISMATIC else 1.0 for k in robot.joint_types], dt)
    R0, p0, a = (xp.asarray(x, dt) for x in (robot.placement_R, robot.placement_p, robot.axis))
    return (R0, p0, a, revolute) + tuple(xp.asarray(x, dt) for x in (robot.mass, robot.com, robot.inertia))


def _forward(xp, parent, joint, q, qd, qdd):
    """Newton-Euler forward step of one joint: the parent's motion (w, v, dw, dv) (..., 3) each, in its
    frame, to this joint's, and this body's (f, t) at the joint origin, in its frame; with the joint's
    pose (R, p) in its parent's frame. q, qd, qdd (...,): this joint's."""
    R0, p0, a, revolute, m, c, Ic = joint
    wp, vp, dwp, dvp = parent
    R, p = _joint_pose(xp, R0, p0, a, revolute, q)
    sw, sv = a * revolute, a * (1.0 - revolute)  # motion subspace S = (sw, sv)
    qd, qdd = qd[..., None], qdd[..., None]
    w, v = _mtv(xp, R, wp), _mtv(xp, R, vp + _cross(xp, wp, p))
    dw = _mtv(xp, R, dwp) + sw * qdd + _cross(xp, w, sw * qd)
    dv = _mtv(xp, R, dvp + _cross(xp, dwp, p)) + sv * qdd + _cross(xp, w, sv * qd) + _cross(xp, v, sw * qd)
    w, v = w + sw * qd, v + sv * qd
    # body force f = I a + v x* I v, with I the spatial inertia at the joint origin
    h_lin = m[..., None] * (v + _cross(xp, w, c))
    h_ang = _mv(xp, Ic, w) + _cross(xp, c, h_lin)
    a_lin = m[..., None] * (dv + _cross(xp, dw, c))
    a_ang = _mv(xp, Ic, dw) + _cross(xp, c, a_lin)
    return (w, v, dw, dv), (R, p, a_lin + _cross(xp, w, h_lin), a_ang + _cross(xp, w, h_ang) + _cross(xp, v, h_lin))


def _backward(xp, child, body, a, revolute):
    """Newton-Euler backward step: this body's force (f, t) plus its children's ``child`` (in its frame)
    -> the force passed to the parent (in the parent's frame) and the joint torque (...,)."""
    R, p, f, t = body
    f, t = f + child[0], t + child[1]
    tau = xp.sum(f * a * (1.0 - revolute) + t * a * revolute, axis=-1)
    fp = _mv(xp, R, f)
    return (fp, _mv(xp, R, t) + _cross(xp, p, fp)), tau


def _serial(robot: Robot) -> bool:
    """Whether every joint's parent is the joint before it (a chain, no branches)."""
    return robot.parents == tuple(range(-1, robot.n - 1))


def _rnea(xp, robot: Robot, q, qd, qdd, gravity: bool):
    """Newton-Euler on arrays of module xp (jax.numpy or numpy) of one dtype, broadcast to (..., n).

    A serial chain in JAX runs as two ``lax.scan`` over the joints (less than half the unrolled
    program; the ur5 solver compiles in half the time, each step as fast); a tree, or NumPy, unrolls
    the same steps.
    """
    dt = q.dtype
    batch, n = q.shape[:-1], robot.n
    zero = xp.zeros(batch + (3,), dt)
    g = xp.asarray(robot.gravity_vector, dt) if gravity else xp.zeros(3, dt)
    base = (zero, zero, zero, xp.broadcast_to(-g, batch + (3,)))  # at rest, accelerating upwards at -g
    params = _joint_parameters(xp, robot, dt)
    if xp is jnp and _serial(robot):
        joints = tuple(jnp.moveaxis(x, -1, 0) for x in (q, qd, qdd))
        _, bodies = jax.lax.scan(lambda par, xs: _forward(jnp, par, xs[0], *xs[1]), base, (params, joints))
        _, tau = jax.lax.scan(lambda ch, xs: _backward(jnp, ch, xs[0], *xs[1]), (zero, zero),
                              (bodies, (params[2], params[3])), reverse=True)
        return jnp.moveaxis(tau, 0, -1)
    motion, bodies = [None] * n, [None] * n
    for i in range(n):
        par = robot.parents[i]
        motion[i], bodies[i] = _forward(xp, base if par < 0 else motion[par], tuple(x[i] for x in params),
                                        q[..., i], qd[..., i], qdd[..., i])
    child, tau = [(zero, zero)] * n, [None] * n
    for i in reversed(range(n)):
        up, tau[i] = _backward(xp, child[i], bodies[i], params[2][i], params[3][i])
        par = robot.parents[i]
        if par >= 0:
            child[par] = (child[par][0] + up[0], child[par][1] + up[1])
    return xp.stack(tau, axis=-1)


@jax.jit
def inverse_dynamics_derivatives(robot: Robot, q, qd, qdd):
    """Joint torques and their first derivatives: (tau (..., n), d tau/dq, d tau/dqd, d tau/dqdd = M(q)),
    the three Jacobians (..., n, n), row i the torque of joint i, column j the joint differentiated.

    A serial chain by the analytic recursion of Carpentier and Mansard (2018, Pinocchio's
    ``computeRNEADerivatives``) in the base frame, two scans over the joints, about twice as fast
    as n reverse passes of `inverse_dynamics` on the planner's node arrays; a tree by those reverse
    passes. Gravity included; units those of `inverse_dynamics` per unit of q, qd, qdd.
    """
    q, qd, qdd = _check(robot, q, qd, qdd)
    if _serial(robot):
        return _rnea_derivatives_serial(robot, q, qd, qdd)
    tau, vjp = jax.vjp(lambda *x: _rnea(jnp, robot, *x, True), q, qd, qdd)
    rows = jax.lax.map(lambda k: jnp.stack(vjp(jnp.zeros_like(tau).at[..., k].set(1.0))), jnp.arange(robot.n))
    dq, dqd, dqdd = jnp.moveaxis(rows, 0, -2)  # (3, ..., n, n): rows k
    return tau, dq, dqd, dqdd


def _skew(v):
    """(..., 3) -> (..., 3, 3), skew(v) x = v x x."""
    z = jnp.zeros_like(v[..., 0])
    return jnp.stack([jnp.stack([z, -v[..., 2], v[..., 1]], -1), jnp.stack([v[..., 2], z, -v[..., 0]], -1),
                      jnp.stack([-v[..., 1], v[..., 0], z], -1)], -2)


def _blocks(a, b, c, d):
    """The 6 x 6 matrix [[a, b], [c, d]] of (..., 3, 3) blocks."""
    return jnp.concatenate([jnp.concatenate([a, b], -1), jnp.concatenate([c, d], -1)], -2)


def _motion_cross(v, m):
    """v x m of spatial motions (..., 6), (linear, angular) components, as Pinocchio orders them."""
    return jnp.concatenate([jnp.cross(v[..., 3:], m[..., :3]) + jnp.cross(v[..., :3], m[..., 3:]),
                            jnp.cross(v[..., 3:], m[..., 3:])], -1)


def _force_cross(v, f):
    """v x* f: motion v (..., 6) acting on force f (..., 6)."""
    return jnp.concatenate([jnp.cross(v[..., 3:], f[..., :3]),
                            jnp.cross(v[..., 3:], f[..., 3:]) + jnp.cross(v[..., :3], f[..., :3])], -1)


def _rnea_derivatives_serial(robot: Robot, q, qd, qdd):
    """`inverse_dynamics_derivatives` of a serial chain: a forward scan for every joint's motion
    subspace S, velocity, acceleration (gravity as the base's), world inertia Y, body force, and the
    columns dV/dq, dA/dq, dA/dqd, dY; a backward scan accumulating the subtree inertias and forces
    and giving row i (j >= i) and column i (j > i) of each Jacobian."""
    dt, batch, n = q.dtype, q.shape[:-1], robot.n
    R0, p0, a, revolute, mass, com, Ic = _joint_parameters(jnp, robot, dt)
    eye = jnp.eye(3, dtype=dt)
    zero = jnp.zeros(batch + (6,), dt)
    gravity = jnp.concatenate([-jnp.asarray(robot.gravity_vector, dt), jnp.zeros(3, dt)])
    start = (jnp.broadcast_to(eye, batch + (3, 3)), jnp.zeros(batch + (3,), dt), zero, jnp.broadcast_to(gravity, zero.shape))

    def forward(parent, xs):
        (R0i, p0i, ai, rev, m, c, I), (qi, qdi, qddi) = xs
        Rp, pp, vp, ap = parent  # parent's world pose, spatial velocity and acceleration (gravity included)
        Rl, pl = _joint_pose(jnp, R0i, p0i, ai, rev, qi)
        R, p = Rp @ Rl, pp + _mv(jnp, Rp, pl)
        z = _mv(jnp, R, ai)
        S = jnp.concatenate([jnp.cross(p, z) * rev + z * (1.0 - rev), z * rev], -1)
        v = vp + S * qdi[..., None]
        acc = ap + S * qddi[..., None] + _motion_cross(v, S * qdi[..., None])
        C = _skew(p + _mv(jnp, R, c))  # the centre of mass, in the base frame
        Y = _blocks(m * jnp.broadcast_to(eye, C.shape), -m * C, m * C, R @ I @ jnp.swapaxes(R, -1, -2) - m * C @ C)
        h = _mv(jnp, Y, v)
        f = _mv(jnp, Y, acc) + _force_cross(v, h)
        dVdq = _motion_cross(vp, S)
        dAdq = _motion_cross(ap, S) + _motion_cross(vp, dVdq)
        dAdv = _motion_cross(v, S) + dVdq
        # dY: v x* Y - Y (v x), the inertia's rate of change, plus the matrix of dv -> dv x* h. Y is
        # symmetric, so v x* Y = -(Y (v x))^T, and the rows of Y (v x) are cross products with the parts
        # of v (a^T skew(b) = (a x b)^T): no 6 x 6 products
        w, vl = v[..., None, 3:], v[..., None, :3]
        YX = jnp.concatenate([jnp.cross(Y[..., :3], w), jnp.cross(Y[..., :3], vl) + jnp.cross(Y[..., 3:], w)], -1)
        hl, ha = _skew(-h[..., :3]), _skew(-h[..., 3:])
        dY = -jnp.swapaxes(YX, -1, -2) - YX + _blocks(jnp.zeros_like(hl), hl, hl, ha)
        return (R, p, v, acc), (S, Y, dY, f, dVdq, dAdq, dAdv)

    joints = tuple(jnp.moveaxis(x, -1, 0) for x in (q, qd, qdd))
    _, per_joint = jax.lax.scan(forward, start, ((R0, p0, a, revolute, mass, com, Ic), joints))
    cols = jnp.zeros(batch + (6, n), dt)
    dot = lambda cols, m: jnp.einsum("...aj,...a->...j", cols, m)  # (..., n): m . column j

    def backward(child, xs):
        Yc, dYc, fc, dFda, dYtS, dFdq, dFdv = child
        i, (S, Y, dY, f, dVdq, dAdq, dAdv) = xs
        Y, dY, f = Y + Yc, dY + dYc, f + fc  # of the subtree of joint i
        dFda = dFda.at[..., i].set(_mv(jnp, Y, S))
        dYtS = dYtS.at[..., i].set(_mv(jnp, jnp.swapaxes(dY, -1, -2), S))
        dFdq = dFdq.at[..., i].set(_mv(jnp, dY, dVdq) + _mv(jnp, Y, dAdq))
        dFdv = dFdv.at[..., i].set(_mv(jnp, dY, S) + _mv(jnp, Y, dAdv))
        out = (jnp.sum(S * f, -1), dot(dFda, S), dot(dFdq, S), dot(dFda, dAdq) + dot(dYtS, dVdq),
               dot(dFdv, S), dot(dFda, dAdv) + dot(dYtS, S))
        dFdq = dFdq.at[..., i].add(_force_cross(S, f))
        return (Y, dY, f, dFda, dYtS, dFdq, dFdv), out

    child = (jnp.zeros_like(per_joint[1][0]),) * 2 + (zero, cols, cols, cols, cols)
    _, (tau, M, dq_row, dq_col, dv_row, dv_col) = jax.lax.scan(backward, child, (jnp.arange(n), per_joint), reverse=True)
    k = jnp.arange(n)
    upper = k[:, None] <= k[None, :]
    rows = lambda x: jnp.moveaxis(x, 0, -2)  # (n, ..., n) -> (..., n, n), row i from scan step i
    sym = lambda r, c: jnp.where(upper, rows(r), jnp.swapaxes(rows(c), -1, -2))  # rows j >= i, columns below
    return jnp.moveaxis(tau, 0, -1), sym(dq_row, dq_col), sym(dv_row, dv_col), sym(M, M)


@jax.jit
def gravity(robot: Robot, q):
    """Generalised gravity torque G(q), shape (..., n)."""
    (q,) = _check(robot, q)
    zero = jnp.zeros_like(q)
    return inverse_dynamics(robot, q, zero, zero)


@jax.jit
def mass_matrix(robot: Robot, q):
    """Joint-space inertia matrix M(q), shape (..., n, n).

    Inverse dynamics without gravity and velocity is linear in qdd, so column j of
    M is ``rnea(q, 0, e_j)``: evaluated for all j at once by broadcasting.
    """
    (q,) = _check(robot, q)
    eye = jnp.eye(robot.n, dtype=q.dtype)
    qb = q[..., None, :]  # (..., 1, n) against (n, n) unit accelerations
    cols = inverse_dynamics(robot, qb, jnp.zeros_like(qb), eye, gravity=False)  # (..., j, i)
    return jnp.swapaxes(cols, -1, -2)


def _world_poses(xp, robot: Robot, q):
    """World pose (R, p) of every joint frame, a list over the joints."""
    Rs, ps = [], []
    for i, (R, p) in enumerate(_joint_transforms(xp, robot, q)):
        par = robot.parents[i]
        if par < 0:
            Rs.append(R)
            ps.append(p)
        else:
            Rs.append(Rs[par] @ R)
            ps.append(ps[par] + _mv(xp, Rs[par], p))
    return Rs, ps


@jax.jit
def joint_poses(robot: Robot, q):
    """World pose of every joint frame: rotations (..., n, 3, 3), positions (..., n, 3)."""
    (q,) = _check(robot, q)
    Rs, ps = _world_poses(jnp, robot, q)
    return jnp.stack(Rs, axis=-3), jnp.stack(ps, axis=-2)


def _frame_index(robot: Robot, frame: str) -> int:
    if frame not in robot.frame_names:
        raise ValueError(f"unknown frame {frame!r} of {robot.name}; frames: {', '.join(robot.frame_names)}")
    return robot.frame_names.index(frame)


def _point_velocity(xp, robot: Robot, q, qd, frame: str, point):
    """Linear velocity (..., 3) in the base frame of ``point`` (3,) fixed on ``frame``: the sum over the
    frame's ancestor joints of qd_i a_i x (x - p_i) (revolute) or qd_i a_i (prismatic), a_i the world axis."""
    dt = q.dtype
    k = _frame_index(robot, frame)
    j = robot.frame_parents[k]
    v = xp.zeros(q.shape[:-1] + (3,), dt)
    if j < 0:
        return v
    Rs, ps = _world_poses(xp, robot, q)
    x = ps[j] + _mv(xp, Rs[j], xp.asarray(robot.frame_p[k], dt) + xp.asarray(robot.frame_R[k], dt) @ xp.asarray(point, dt))
    i = j
    while i >= 0:
        a = _mv(xp, Rs[i], xp.asarray(robot.axis[i], dt))
        qdi = qd[..., i : i + 1]
        v = v + (a * qdi if robot.joint_types[i] == PRISMATIC else _cross(xp, a, x - ps[i]) * qdi)
        i = robot.parents[i]
    return v


@functools.partial(jax.jit, static_argnames="frame")
def point_velocity(robot: Robot, q, qd, frame: str, point):
    """Linear velocity (..., 3) in m/s, in the base frame, of ``point`` (3,) (m, in the axes of
    ``frame``, a frame name of the URDF) at joint positions q and velocities qd (..., n)."""
    q, qd = _check(robot, q, qd)
    return _point_velocity(jnp, robot, q, qd, frame, jnp.asarray(point, q.dtype))


def point_velocity64(robot: Robot, q, qd, frame: str, point) -> np.ndarray:
    """`point_velocity` in float64 NumPy (..., 3): the same code, nothing compiled."""
    q, qd = np.broadcast_arrays(*[np.asarray(x, dtype=np.float64) for x in (q, qd)])
    if q.shape[-1:] != (robot.n,):
        raise ValueError(f"expected joint arrays of shape (..., {robot.n}) for {robot.name}, got {q.shape}")
    return _point_velocity(np, robot, q, qd, frame, np.asarray(point, dtype=np.float64))


@functools.partial(jax.jit, static_argnames="frame")
def forward_kinematics(robot: Robot, q, frame: Union[str, int]):
    """Pose of a frame in the base frame: position (..., 3) in m, rotation (..., 3, 3).

    ``frame`` is a frame name of the URDF (link or joint) or an int joint index.
    """
    (q,) = _check(robot, q)
    dt = q.dtype
    Rs, ps = joint_poses(robot, q)
    if isinstance(frame, int):
        return ps[..., frame, :], Rs[..., frame, :, :]
    if frame not in robot.frame_names:
        raise ValueError(f"unknown frame {frame!r} of {robot.name}; frames: {', '.join(robot.frame_names)}")
    k = robot.frame_names.index(frame)
    Rf = jnp.asarray(robot.frame_R[k], dt)
    pf = jnp.asarray(robot.frame_p[k], dt)
    j = robot.frame_parents[k]
    if j < 0:
        shape = q.shape[:-1]
        return jnp.broadcast_to(pf, shape + (3,)), jnp.broadcast_to(Rf, shape + (3, 3))
    Rj, pj = Rs[..., j, :, :], ps[..., j, :]
    return pj + _mv(jnp, Rj, pf), Rj @ Rf
