"""Rigid-body inverse dynamics as a CasADi expression, for the IPOPT reference.

The same recursive Newton-Euler algorithm as :mod:`totgc_jax.robot.dynamics`
(Pinocchio's conventions: spatial quantities in the local joint frame, gravity
as an upward base acceleration), built from the same :class:`Robot` fields, so
the reference and the JAX planner optimise the same torque model.
"""
from __future__ import annotations

import casadi as ca
import numpy as np

from ..robot.model import PRISMATIC, Robot


def _axis_rotation(axis: np.ndarray, angle):
    """Rotation about the unit ``axis`` (3,) by the scalar expression ``angle`` (Rodrigues)."""
    x, y, z = axis
    K = ca.DM([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    c, s = ca.cos(angle), ca.sin(angle)
    return ca.DM.eye(3) * c + s * K + (1.0 - c) * ca.DM(np.outer(axis, axis))


def inverse_dynamics_casadi(robot: Robot, q, qd, qdd):
    """Joint torques ``tau = M(q) qdd + C(q, qd) qd + G(q)`` as an (n, 1) CasADi expression.

    q, qd, qdd: (n,) or (n, 1) CasADi SX/MX expressions, or numbers (then the
    result is a ``casadi.DM``). Wrap a symbolic result in a ``casadi.Function``
    to evaluate it.
    """
    n = robot.n
    q, qd, qdd = (ca.vec(x) if isinstance(x, (ca.SX, ca.MX, ca.DM)) else ca.DM(np.reshape(x, (-1, 1))) for x in (q, qd, qdd))
    for x in (q, qd, qdd):
        if x.shape != (n, 1):
            raise ValueError(f"expected joint vectors of length {n} for {robot.name}, got shape {x.shape}")
    zero = ca.DM.zeros(3, 1)
    X, w, v, dw, dv, f, t = [None] * n, [None] * n, [None] * n, [None] * n, [None] * n, [None] * n, [None] * n
    for i in range(n):
        a = ca.DM(robot.axis[i])
        R0, p = ca.DM(robot.placement_R[i]), ca.DM(robot.placement_p[i])
        if robot.joint_types[i] == PRISMATIC:
            R, p = R0, p + ca.mtimes(R0, a * q[i])
        else:
            R = ca.mtimes(R0, _axis_rotation(robot.axis[i], q[i]))
        X[i] = (R, p)
        par = robot.parents[i]
        if par < 0:  # base at rest, accelerating upwards at -g (gravity trick)
            wp, vp, dwp, dvp = zero, zero, zero, -ca.DM(robot.gravity_vector)
        else:
            wp, vp, dwp, dvp = w[par], v[par], dw[par], dv[par]
        # motion of the parent expressed in joint i's frame
        wi = ca.mtimes(R.T, wp)
        vi = ca.mtimes(R.T, vp + ca.cross(wp, p))
        dwi = ca.mtimes(R.T, dwp)
        dvi = ca.mtimes(R.T, dvp + ca.cross(dwp, p))
        if robot.joint_types[i] == PRISMATIC:
            dvi = dvi + a * qdd[i] + ca.cross(wi, a * qd[i])
            vi = vi + a * qd[i]
        else:
            dwi = dwi + a * qdd[i] + ca.cross(wi, a * qd[i])
            dvi = dvi + ca.cross(vi, a * qd[i])
            wi = wi + a * qd[i]
        w[i], v[i], dw[i], dv[i] = wi, vi, dwi, dvi
        # body wrench f = I a + v x* I v, spatial inertia at the joint origin
        m, c, Ic = float(robot.mass[i]), ca.DM(robot.com[i]), ca.DM(robot.inertia[i])
        h_lin = m * (vi + ca.cross(wi, c))
        h_ang = ca.mtimes(Ic, wi) + ca.cross(c, h_lin)
        a_lin = m * (dvi + ca.cross(dwi, c))
        a_ang = ca.mtimes(Ic, dwi) + ca.cross(c, a_lin)
        f[i] = a_lin + ca.cross(wi, h_lin)
        t[i] = a_ang + ca.cross(wi, h_ang) + ca.cross(vi, h_lin)
    tau = [None] * n
    for i in reversed(range(n)):
        a = ca.DM(robot.axis[i])
        tau[i] = ca.dot(f[i] if robot.joint_types[i] == PRISMATIC else t[i], a)
        par = robot.parents[i]
        if par >= 0:
            R, p = X[i]
            fp = ca.mtimes(R, f[i])
            f[par] = f[par] + fp
            t[par] = t[par] + ca.mtimes(R, t[i]) + ca.cross(p, fp)
    return ca.vertcat(*tau)


def inverse_dynamics_function(robot: Robot, sym=ca.SX) -> ca.Function:
    """``casadi.Function('rnea', [q, qd, qdd], [tau])`` with (n, 1) inputs and output."""
    q, qd, qdd = (sym.sym(name, robot.n) for name in ("q", "qd", "qdd"))
    return ca.Function("rnea", [q, qd, qdd], [inverse_dynamics_casadi(robot, q, qd, qdd)], ["q", "qd", "qdd"], ["tau"])
