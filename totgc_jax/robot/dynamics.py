"""Rigid-body dynamics of a :class:`~totgc_jax.robot.model.Robot` in JAX.

All functions are pure and jit-compiled at this boundary, accept any leading
batch shape ``(..., n)``, compute in the dtype of their inputs (float32 or
float64) and are vmap- and grad-able. The joint loops are unrolled at trace time
(a handful of joints): measured faster to differentiate than a lax.scan. Conventions are Pinocchio's: joint frames, spatial quantities
expressed in the local joint frame, ``tau = rnea(q, qd, qdd)``.
"""
from __future__ import annotations

import functools
from typing import Union

import jax
import jax.numpy as jnp

from .model import PRISMATIC, Robot


def _mv(R, v):
    """R @ v for (..., 3, 3) x (..., 3)."""
    return jnp.einsum("...ij,...j->...i", R, v)


def _mtv(R, v):
    """R.T @ v for (..., 3, 3) x (..., 3)."""
    return jnp.einsum("...ji,...j->...i", R, v)


def _axis_rotation(axis, angle):
    """Rotation matrix about unit ``axis`` (3,) by ``angle`` (...,) (Rodrigues)."""
    c, s = jnp.cos(angle)[..., None, None], jnp.sin(angle)[..., None, None]
    x, y, z = axis
    K = jnp.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]], dtype=axis.dtype)
    return jnp.eye(3, dtype=axis.dtype) * c + s * K + (1.0 - c) * jnp.outer(axis, axis)


def _joint_transforms(robot: Robot, q):
    """Per joint: pose (R, p) of joint i's frame in its parent's frame at configuration q."""
    dt = q.dtype
    out = []
    for i, kind in enumerate(robot.joint_types):
        R0 = jnp.asarray(robot.placement_R[i], dt)
        p0 = jnp.asarray(robot.placement_p[i], dt)
        a = jnp.asarray(robot.axis[i], dt)
        qi = q[..., i]
        if kind == PRISMATIC:
            R = jnp.broadcast_to(R0, qi.shape + (3, 3))
            p = p0 + _mv(R0, a * qi[..., None])
        else:
            R = R0 @ _axis_rotation(a, qi)
            p = jnp.broadcast_to(p0, qi.shape + (3,))
        out.append((R, p))
    return out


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
    q, qd, qdd = _check(robot, q, qd, qdd)
    dt = q.dtype
    batch = q.shape[:-1]
    zero = jnp.zeros(batch + (3,), dt)
    g = jnp.asarray(robot.gravity_vector, dt) if gravity else jnp.zeros(3, dt)
    X = _joint_transforms(robot, q)
    n = robot.n
    w, v, dw, dv, f, t = [None] * n, [None] * n, [None] * n, [None] * n, [None] * n, [None] * n
    for i in range(n):
        R, p = X[i]
        par = robot.parents[i]
        if par < 0:  # base: at rest, accelerating upwards at -g (gravity trick)
            wp, vp, dwp, dvp = zero, zero, zero, jnp.broadcast_to(-g, batch + (3,))
        else:
            wp, vp, dwp, dvp = w[par], v[par], dw[par], dv[par]
        # motion of the parent expressed in joint i's frame
        wi = _mtv(R, wp)
        vi = _mtv(R, vp + jnp.cross(wp, p))
        dwi = _mtv(R, dwp)
        dvi = _mtv(R, dvp + jnp.cross(dwp, p))
        a = jnp.asarray(robot.axis[i], dt)
        qdi, qddi = qd[..., i : i + 1], qdd[..., i : i + 1]
        if robot.joint_types[i] == PRISMATIC:
            # S = (0, a): v += a qd; a += a qdd + w x a qd
            dvi = dvi + a * qddi + jnp.cross(wi, a * qdi)
            vi = vi + a * qdi
        else:
            # S = (a, 0): w += a qd; motion cross product v x S qd
            dwi = dwi + a * qddi + jnp.cross(wi, a * qdi)
            dvi = dvi + jnp.cross(vi, a * qdi)
            wi = wi + a * qdi
        w[i], v[i], dw[i], dv[i] = wi, vi, dwi, dvi
        # body force f = I a + v x* I v, with I the spatial inertia at the joint origin
        m = jnp.asarray(robot.mass[i], dt)
        c = jnp.asarray(robot.com[i], dt)
        Ic = jnp.asarray(robot.inertia[i], dt)
        h_lin = m * (vi + jnp.cross(wi, c))
        h_ang = _mv(Ic, wi) + jnp.cross(c, h_lin)
        a_lin = m * (dvi + jnp.cross(dwi, c))
        a_ang = _mv(Ic, dwi) + jnp.cross(c, a_lin)
        f[i] = a_lin + jnp.cross(wi, h_lin)
        t[i] = a_ang + jnp.cross(wi, h_ang) + jnp.cross(vi, h_lin)
    tau = [None] * n
    for i in reversed(range(n)):
        a = jnp.asarray(robot.axis[i], dt)
        tau[i] = jnp.sum((f[i] if robot.joint_types[i] == PRISMATIC else t[i]) * a, axis=-1)
        par = robot.parents[i]
        if par >= 0:
            R, p = X[i]
            fp = _mv(R, f[i])
            f[par] = f[par] + fp
            t[par] = t[par] + _mv(R, t[i]) + jnp.cross(p, fp)
    return jnp.stack(tau, axis=-1)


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


@jax.jit
def joint_poses(robot: Robot, q):
    """World pose of every joint frame: rotations (..., n, 3, 3), positions (..., n, 3)."""
    (q,) = _check(robot, q)
    X = _joint_transforms(robot, q)
    Rs, ps = [], []
    for i, (R, p) in enumerate(X):
        par = robot.parents[i]
        if par < 0:
            Rs.append(R)
            ps.append(p)
        else:
            Rs.append(Rs[par] @ R)
            ps.append(ps[par] + _mv(Rs[par], p))
    return jnp.stack(Rs, axis=-3), jnp.stack(ps, axis=-2)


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
    return pj + _mv(Rj, pf), Rj @ Rf
