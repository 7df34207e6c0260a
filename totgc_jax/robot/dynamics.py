"""Rigid-body dynamics of a :class:`~totgc_jax.robot.model.Robot` in JAX.

All functions are pure and jit-compiled at this boundary, accept any leading
batch shape ``(..., n)``, compute in the dtype of their inputs (float32 or
float64) and are vmap- and grad-able. Conventions are Pinocchio's: joint frames, spatial quantities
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


def _joint_parameters(robot: Robot, dt):
    """Per-joint constants stacked on a leading joint axis, in dtype dt (for lax.scan)."""
    rev = jnp.asarray([kind != PRISMATIC for kind in robot.joint_types], dt)
    return dict(
        R0=jnp.asarray(robot.placement_R, dt), p0=jnp.asarray(robot.placement_p, dt),
        axis=jnp.asarray(robot.axis, dt), rev=rev, mass=jnp.asarray(robot.mass, dt),
        com=jnp.asarray(robot.com, dt), inertia=jnp.asarray(robot.inertia, dt),
    )


def _joint_transform(P, qi):
    """Pose (R, p) of a joint's frame in its parent's frame; qi (...,) its coordinate."""
    R = P["R0"] @ _axis_rotation(P["axis"], qi * P["rev"])
    p = P["p0"] + _mv(P["R0"], P["axis"] * (qi * (1.0 - P["rev"]))[..., None])
    return R, p


def _require_chain(robot: Robot):
    if robot.parents != tuple(range(-1, robot.n - 1)):
        raise ValueError(f"{robot.name}: only serial chains are supported (joint parents {robot.parents})")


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
    drops the gravity term (then ``tau = M qdd + C qd``). The two passes over the
    chain are ``lax.scan`` loops, so compile time does not grow with the joint count.
    """
    _require_chain(robot)
    q, qd, qdd = _check(robot, q, qd, qdd)
    dt = q.dtype
    batch = q.shape[:-1]
    zero = jnp.zeros(batch + (3,), dt)
    g = jnp.asarray(robot.gravity_vector, dt) if gravity else jnp.zeros(3, dt)
    P = _joint_parameters(robot, dt)
    joint_last = lambda x: jnp.moveaxis(x, -1, 0)

    def forward(parent, xs):
        Pi, qi, qdi, qddi = xs
        wp, vp, dwp, dvp = parent  # parent motion (base: at rest, accelerating at -g)
        R, p = _joint_transform(Pi, qi)
        a, rev = Pi["axis"], Pi["rev"]
        s_ang, s_lin = a * rev, a * (1.0 - rev)  # motion subspace S = (s_ang, s_lin)
        wi = _mtv(R, wp)
        vi = _mtv(R, vp + jnp.cross(wp, p))
        dwi = _mtv(R, dwp) + s_ang * qddi[..., None] + jnp.cross(wi, s_ang * qdi[..., None])
        dvi = (_mtv(R, dvp + jnp.cross(dwp, p)) + s_lin * qddi[..., None]
               + jnp.cross(wi, s_lin * qdi[..., None]) + jnp.cross(vi, s_ang * qdi[..., None]))
        wi = wi + s_ang * qdi[..., None]
        vi = vi + s_lin * qdi[..., None]
        # body force f = I a + v x* I v, I the spatial inertia about the joint origin
        m, c, Ic = Pi["mass"], Pi["com"], Pi["inertia"]
        h_lin = m * (vi + jnp.cross(wi, c))
        h_ang = _mv(Ic, wi) + jnp.cross(c, h_lin)
        a_lin = m * (dvi + jnp.cross(dwi, c))
        a_ang = _mv(Ic, dwi) + jnp.cross(c, a_lin)
        f = a_lin + jnp.cross(wi, h_lin)
        t = a_ang + jnp.cross(wi, h_ang) + jnp.cross(vi, h_lin)
        return (wi, vi, dwi, dvi), (f, t, R, p)

    base = (zero, zero, zero, jnp.broadcast_to(-g, batch + (3,)))
    _, (f, t, R, p) = jax.lax.scan(forward, base, (P, joint_last(q), joint_last(qd), joint_last(qdd)))

    def backward(child, xs):
        fi, ti, Pi, Rc, pc = xs
        fc, tc = child  # force of the child body, in the child's frame
        fc_here = _mv(Rc, fc)
        fi = fi + fc_here
        ti = ti + _mv(Rc, tc) + jnp.cross(pc, fc_here)
        tau = jnp.sum(ti * Pi["axis"] * Pi["rev"] + fi * Pi["axis"] * (1.0 - Pi["rev"]), axis=-1)
        return (fi, ti), tau

    # child transforms shifted by one joint; the last joint has no child
    eye = jnp.broadcast_to(jnp.eye(3, dtype=dt), R.shape[1:])
    Rc = jnp.concatenate([R[1:], eye[None]])
    pc = jnp.concatenate([p[1:], zero[None]])
    _, tau = jax.lax.scan(backward, (zero, zero), (f, t, P, Rc, pc), reverse=True)
    return jnp.moveaxis(tau, 0, -1)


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
    _require_chain(robot)
    (q,) = _check(robot, q)
    dt = q.dtype
    P = _joint_parameters(robot, dt)

    def step(parent, xs):
        Pi, qi = xs
        Rp, pp = parent
        R, p = _joint_transform(Pi, qi)
        pose = (Rp @ R, pp + _mv(Rp, p))
        return pose, pose

    batch = q.shape[:-1]
    base = (jnp.broadcast_to(jnp.eye(3, dtype=dt), batch + (3, 3)), jnp.zeros(batch + (3,), dt))
    _, (Rs, ps) = jax.lax.scan(step, base, (P, jnp.moveaxis(q, -1, 0)))
    return jnp.moveaxis(Rs, 0, -3), jnp.moveaxis(ps, 0, -2)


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
