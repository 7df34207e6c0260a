"""Validation of ``totgc_jax.robot.dynamics``.

* against Pinocchio (``pin.rnea``, ``computeGeneralizedGravity``, ``crba``,
  ``computeRNEADerivatives``, frame placements) for every built-in robot and a
  custom URDF with unaligned, prismatic and branching joints;
* against pytorch-kinematics for forward kinematics;
* against textbook closed forms (planar 2-link arm, pendulum), so that a
  convention error shared with Pinocchio cannot hide;
* jit / vmap / grad, leading batch shapes, float32 and float64.

Relative error (``rel_err``) is per sample ``max|a - b| / max(max|b|, 1)`` over
the sample's entries, then the maximum over the batch. float64 runs inside
``jax.enable_x64(True)``, float32 inside ``jax.enable_x64(False)``: nothing is
switched globally. Run with ``-rP`` to see the measured errors.
"""
from __future__ import annotations

import dataclasses
import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pinocchio as pin
import pytest

import totgc_jax as tg
from totgc_jax.robot import dynamics as dyn
from totgc_jax.robot import pinocchio_model

ROBOTS = ["ur5", "ur10", "panda", "xarm7"]
N_SAMPLES = 1000  # per robot, values / gravity / mass matrix
N_DERIV = 100  # per robot, derivatives
QDD_LIMIT = 10.0  # rad/s^2 (m/s^2): nominal acceleration limit; samples go up to 2x
TOL = {"float64": 1e-10, "float32": 1e-4}
#: frames checked by name (base, intermediate links, end effector, tool; panda: a locked finger)
FK_FRAMES = {
    "ur5": ["base_link", "shoulder_link", "forearm_link", "wrist_3_link", "ee_link", "tool0"],
    "ur10": ["base_link", "shoulder_link", "forearm_link", "wrist_3_link", "ee_link", "tool0"],
    "panda": ["panda_link0", "panda_link1", "panda_link4", "panda_link7", "panda_link8", "panda_hand",
              "panda_leftfinger", "panda_hand_tcp"],
    "xarm7": ["link_base", "link1", "link4", "link7", "link_eef"],
}
#: end link of the pytorch-kinematics serial chain (panda: fingers are locked, stop at the TCP)
PK_END_LINK = {"ur5": "tool0", "ur10": "tool0", "panda": "panda_hand_tcp", "xarm7": "link_eef"}
N_FK = 200  # samples for forward kinematics


def rel_err(a, b, batch_ndim: int = 1) -> float:
    """Max over the batch of per-sample ``max|a - b| / max(max|b|, 1)``."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    axes = tuple(range(batch_ndim, b.ndim))
    num = np.max(np.abs(a - b), axis=axes)
    den = np.maximum(np.max(np.abs(b), axis=axes), 1.0)
    return float(np.max(num / den))


def sample_states(robot, n: int, seed: int):
    """Random (q, qd, qdd), each (n, robot.n), float64 holding float32-representable values.

    q is uniform over the joint range clipped to [-2 pi, 2 pi], qd uniform in
    +-2x the URDF velocity limit, qdd uniform in +-2x ``QDD_LIMIT``. Rounding to
    float32 first lets the float32 and float64 tests share one Pinocchio reference.
    """
    rng = np.random.default_rng(seed)
    lo = np.clip(robot.position_lower, -2 * np.pi, 2 * np.pi)
    hi = np.clip(robot.position_upper, -2 * np.pi, 2 * np.pi)
    q = rng.uniform(lo, hi, (n, robot.n))
    qd = rng.uniform(-2.0, 2.0, (n, robot.n)) * robot.velocity_limit
    qdd = rng.uniform(-2.0 * QDD_LIMIT, 2.0 * QDD_LIMIT, (n, robot.n))
    return tuple(x.astype(np.float32).astype(np.float64) for x in (q, qd, qdd))


def symmetrised(M):
    """Full matrix from the upper triangle that ``pin.crba`` fills."""
    return np.triu(M) + np.triu(M, 1).T


def pin_reference(model, q, qd, qdd):
    """Pinocchio's tau, G and M for each sample (plain loop).

    Pinocchio may return views of ``data`` that the next call overwrites: copy each result.
    """
    data = model.createData()
    tau = np.array([np.array(pin.rnea(model, data, *x)) for x in zip(q, qd, qdd)])
    g = np.array([np.array(pin.computeGeneralizedGravity(model, data, x)) for x in q])
    M = np.array([symmetrised(pin.crba(model, data, x)) for x in q])
    return tau, g, M


def pin_poses(model, q, frames):
    """Pinocchio's joint placements (data.oMi) and frame placements (data.oMf) of ``frames``,
    as positions (N, J or F, 3) and rotations (N, J or F, 3, 3)."""
    data = model.createData()
    ids = [model.getFrameId(f, pin.BODY) for f in frames]
    out = []
    for x in q:
        pin.framesForwardKinematics(model, data, x)
        oMi, oMf = [data.oMi[j] for j in range(1, model.njoints)], [data.oMf[i] for i in ids]
        out.append([[np.array(X.translation) for X in oMi], [np.array(X.rotation) for X in oMi],
                    [np.array(X.translation) for X in oMf], [np.array(X.rotation) for X in oMf]])
    return [np.array(x) for x in zip(*out)]


def our_poses(robot, q, frames):
    """``joint_poses`` and ``forward_kinematics`` of ``frames``, laid out like ``pin_poses``."""
    R_joint, p_joint = dyn.joint_poses(robot, q)
    poses = [dyn.forward_kinematics(robot, q, f) for f in frames]
    return p_joint, R_joint, jnp.stack([p for p, _ in poses], -2), jnp.stack([R for _, R in poses], -3)


@jax.jit
def dynamics_all(robot, q, qd, qdd):
    """(tau, G, M) in one batched evaluation."""
    return dyn.inverse_dynamics(robot, q, qd, qdd), dyn.gravity(robot, q), dyn.mass_matrix(robot, q)


@jax.jit
def rnea_jacobians(robot, q, qd, qdd):
    """Per sample, jacfwd of inverse dynamics wrt (q, qd, qdd): three (N, n, n) arrays."""
    jac = jax.jacfwd(dyn.inverse_dynamics, argnums=(1, 2, 3))
    return jax.vmap(jac, in_axes=(None, 0, 0, 0))(robot, q, qd, qdd)


def structure_only(robot):
    """``robot`` without its names and frames, which the dynamics do not read.

    The dynamics are jitted with the robot as an argument, so robots with the same
    joint types and tree (ur5 and ur10; panda and xarm7) then share compilations:
    this halves the test time, which compilation dominates.
    """
    return dataclasses.replace(robot, name="arm", joint_names=tuple(f"q{i}" for i in range(robot.n)),
                               frame_R=np.zeros((0, 3, 3)), frame_p=np.zeros((0, 3)), frame_names=(),
                               frame_parents=(), urdf_path=None, locked=())


@dataclasses.dataclass
class Case:
    """A robot with random states and Pinocchio's results for them."""

    robot: tg.Robot
    model: object
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    tau: np.ndarray
    g: np.ndarray
    M: np.ndarray


def make_case(robot, model, n=N_SAMPLES, seed=0) -> Case:
    q, qd, qdd = sample_states(robot, n, seed)
    return Case(robot, model, q, qd, qdd, *pin_reference(model, q, qd, qdd))


@pytest.fixture(scope="module", params=ROBOTS)
def case(request) -> Case:
    robot = tg.load_robot(request.param)
    return make_case(robot, pinocchio_model(robot), seed=ROBOTS.index(request.param))


# ---------------------------------------------------------------- Pinocchio

@pytest.mark.parametrize("dtype", ["float64", "float32"])
def test_dynamics_match_pinocchio(case, dtype):
    """Batched JAX tau, G, M in ``dtype`` against the Pinocchio reference."""
    with jax.enable_x64(dtype == "float64"):
        args = [x.astype(dtype) for x in (case.q, case.qd, case.qdd)]
        tau, g, M = dynamics_all(structure_only(case.robot), *args)
        assert tau.dtype == g.dtype == M.dtype == np.dtype(dtype)
        assert tau.shape == g.shape == case.q.shape and M.shape == case.M.shape
        errs = dict(tau=rel_err(tau, case.tau), gravity=rel_err(g, case.g), M=rel_err(M, case.M))
    print(f"{case.robot.name} {dtype} max rel err: " + ", ".join(f"{k} {v:.1e}" for k, v in errs.items()))
    assert max(errs.values()) <= TOL[dtype], errs


def test_numpy_dynamics_match_pinocchio(case):
    """inverse_dynamics64 (the same Newton-Euler code on NumPy arrays) against the Pinocchio reference."""
    tau = dyn.inverse_dynamics64(case.robot, case.q, case.qd, case.qdd)
    assert tau.dtype == np.float64 and tau.shape == case.q.shape
    assert rel_err(tau, case.tau) <= TOL["float64"]
    g = dyn.inverse_dynamics64(case.robot, case.q[0], 0.0, 0.0)  # broadcasting, one pose
    assert g.shape == (case.robot.n,) and rel_err(g[None], case.g[:1]) <= TOL["float64"]


def pinocchio_derivatives(model, q, qd, qdd):
    """computeRNEADerivatives per sample: (dq, dqd, dqdd) each (N, n, n), M symmetrised."""
    data = model.createData()
    ref = [np.array(r) for r in zip(*[[np.array(d) for d in pin.computeRNEADerivatives(model, data, *x)]
                                      for x in zip(q, qd, qdd)])]
    ref[2] = np.array([symmetrised(M) for M in ref[2]])
    return ref


def test_derivatives_match_pinocchio(case):
    """jacfwd of RNEA wrt (q, qd, qdd), and the analytic inverse_dynamics_derivatives, against
    computeRNEADerivatives."""
    q, qd, qdd = (x[:N_DERIV] for x in (case.q, case.qd, case.qdd))
    ref = pinocchio_derivatives(case.model, q, qd, qdd)
    robot = structure_only(case.robot)
    with jax.enable_x64(True):
        ad = rnea_jacobians(robot, q, qd, qdd)
        tau, *analytic = jax.jit(dyn.inverse_dynamics_derivatives)(robot, q, qd, qdd)
    for name, ours in (("jacfwd", ad), ("analytic", analytic)):
        errs = {k: rel_err(a, b) for k, a, b in zip(("dq", "dqd", "dqdd"), ours, ref)}
        print(f"{case.robot.name} {name} derivative max rel err: " + ", ".join(f"{k} {v:.1e}" for k, v in errs.items()))
        assert max(errs.values()) <= 1e-8, errs
    assert rel_err(tau, case.tau[:N_DERIV]) <= TOL["float64"]


@pytest.fixture(scope="module")
def fk(case):
    """Our float64 joint and frame poses for the first ``N_FK`` samples (one jit per robot)."""
    frames = FK_FRAMES[case.robot.name]
    with jax.enable_x64(True):
        poses = jax.jit(our_poses, static_argnums=2)(case.robot, case.q[:N_FK], tuple(frames))
        return frames, [np.asarray(x) for x in poses]


def test_forward_kinematics_matches_pinocchio(case, fk):
    """All joint frames (data.oMi) and the named frames incl. the end effector (data.oMf)."""
    frames, ours = fk
    ref = pin_poses(case.model, case.q[:N_FK], frames)
    err_p = max(float(np.abs(a - b).max()) for a, b in zip(ours[::2], ref[::2]))
    err_R = max(float(np.abs(a - b).max()) for a, b in zip(ours[1::2], ref[1::2]))
    print(f"{case.robot.name} FK vs Pinocchio ({case.robot.n} joints, {len(frames)} frames): "
          f"pos {err_p:.1e} m, rot {err_R:.1e}")
    assert max(err_p, err_R) <= 1e-10


def test_forward_kinematics_matches_pytorch_kinematics(case, fk):
    """Named frames on the serial chain base -> end effector against pytorch-kinematics in float64.

    pytorch-kinematics parses the URDF origins in float32 even when the chain is
    moved to float64, which bounds the agreement at ~1e-7.
    """
    torch = pytest.importorskip("torch")
    pk = pytest.importorskip("pytorch_kinematics")
    robot, (frames, (_, _, p, R)) = case.robot, fk
    with open(robot.urdf_path, "rb") as f:
        chain = pk.build_serial_chain_from_urdf(f.read(), PK_END_LINK[robot.name]).to(dtype=torch.float64)
    assert chain.get_joint_parameter_names() == list(robot.joint_names)
    poses = chain.forward_kinematics(torch.tensor(case.q[:N_FK]), end_only=False)
    idx = [k for k, name in enumerate(frames) if name in poses]
    assert frames.index(PK_END_LINK[robot.name]) in idx and len(idx) >= 4
    T = np.stack([poses[frames[k]].get_matrix().numpy() for k in idx], 1)
    err_p = float(np.abs(p[:, idx] - T[..., :3, 3]).max())
    err_R = float(np.abs(R[:, idx] - T[..., :3, :3]).max())
    print(f"{robot.name} FK vs pytorch-kinematics ({len(idx)} frames): pos {err_p:.1e} m, rot {err_R:.1e}")
    assert max(err_p, err_R) <= 1e-6


def urdf(name, links, joints) -> str:
    """URDF text from ``links`` {name: (mass, com xyz, (ixx, ixy, ixz, iyy, iyz, izz)) or None}
    and ``joints`` [(name, type, parent, child, xyz, rpy, axis)]."""
    out = [f'<robot name="{name}">']
    for lname, inertial in links.items():
        if inertial is None:
            out.append(f'<link name="{lname}"/>')
            continue
        m, c, (ixx, ixy, ixz, iyy, iyz, izz) = inertial
        out.append(
            f'<link name="{lname}"><inertial><origin xyz="{" ".join(map(str, c))}"/><mass value="{m}"/>'
            f'<inertia ixx="{ixx}" ixy="{ixy}" ixz="{ixz}" iyy="{iyy}" iyz="{iyz}" izz="{izz}"/></inertial></link>'
        )
    for jname, kind, parent, child, xyz, rpy, axis in joints:
        out.append(
            f'<joint name="{jname}" type="{kind}"><parent link="{parent}"/><child link="{child}"/>'
            f'<origin xyz="{" ".join(map(str, xyz))}" rpy="{" ".join(map(str, rpy))}"/>'
            + ("" if kind == "fixed" else f'<axis xyz="{" ".join(map(str, axis))}"/>'
               '<limit lower="-3" upper="3" effort="100" velocity="5"/>')
            + "</joint>"
        )
    return "\n".join(out + ["</robot>"])


def load_urdf(tmp_path, name, links, joints):
    """Write ``urdf(name, links, joints)`` to ``tmp_path/name.urdf`` and load it."""
    path = tmp_path / f"{name}.urdf"
    path.write_text(urdf(name, links, joints))
    return tg.load_robot(str(path))


def test_mixed_joints_match_pinocchio(tmp_path):
    """Inverse dynamics and poses with unaligned revolute and prismatic axes, an aligned
    prismatic joint, rotated origins and a branch (j2 and j4 both hang off link a)."""
    inertia = lambda m, c: (m, c, (0.03, 0.004, -0.002, 0.02, 0.003, 0.025))  # noqa: E731
    links = {"base": None, "a": inertia(2.0, (0.1, 0.05, 0.2)), "b": inertia(1.5, (0.0, -0.1, 0.1)),
             "c": inertia(0.8, (0.2, 0.0, -0.05)), "d": inertia(1.1, (-0.05, 0.1, 0.0)), "tip": None}
    joints = [
        ("j1", "revolute", "base", "a", (0.0, 0.0, 0.3), (0.1, -0.2, 0.3), (0.6, 0.0, 0.8)),
        ("j2", "prismatic", "a", "b", (0.2, 0.1, 0.4), (0.0, 0.5, 0.0), (0.0, 0.0, 1.0)),
        ("j3", "revolute", "b", "c", (0.0, 0.3, 0.0), (0.3, 0.0, -0.4), (0.0, 1.0, 0.0)),
        ("j4", "prismatic", "a", "d", (-0.1, 0.0, 0.2), (0.0, 0.0, 0.7), (0.0, 0.6, 0.8)),
        ("tip_joint", "fixed", "d", "tip", (0.1, 0.0, 0.2), (0.2, 0.1, 0.0), None),
    ]
    robot = load_urdf(tmp_path, "mixed", links, joints)
    assert robot.joint_types == ("revolute", "prismatic", "revolute", "prismatic")
    assert robot.parents == (-1, 0, 1, 0)
    np.testing.assert_allclose(robot.axis[[0, 3]], [[0.6, 0.0, 0.8], [0.0, 0.6, 0.8]])
    c = make_case(robot, pinocchio_model(robot), n=200)
    ref = pin_poses(c.model, c.q, ["tip"])
    with jax.enable_x64(True):
        tau = dyn.inverse_dynamics(robot, c.q, c.qd, c.qdd)
        poses = jax.jit(our_poses, static_argnums=2)(robot, c.q, ("tip",))
        assert rel_err(tau, c.tau) <= 1e-10
        assert rel_err(dyn.inverse_dynamics64(robot, c.q, c.qd, c.qdd), c.tau) <= 1e-10
        assert max(float(np.abs(a - b).max()) for a, b in zip(poses, ref)) <= 1e-10


@pytest.mark.parametrize("tree", [False, True])
def test_derivatives_with_prismatic_joints_match_pinocchio(tmp_path, tree):
    """inverse_dynamics_derivatives with revolute and prismatic joints on unaligned axes, on a serial
    chain (the analytic recursion) and on a tree (j3 hangs off link a: reverse passes), in float64 and
    float32."""
    inertia = lambda m, c: (m, c, (0.03, 0.004, -0.002, 0.02, 0.003, 0.025))  # noqa: E731
    links = {"base": None, "a": inertia(2.0, (0.1, 0.05, 0.2)), "b": inertia(1.5, (0.0, -0.1, 0.1)),
             "c": inertia(0.8, (0.2, 0.0, -0.05))}
    joints = [
        ("j1", "revolute", "base", "a", (0.0, 0.0, 0.3), (0.1, -0.2, 0.3), (0.6, 0.0, 0.8)),
        ("j2", "prismatic", "a", "b", (0.2, 0.1, 0.4), (0.0, 0.5, 0.0), (0.0, 0.6, 0.8)),
        ("j3", "revolute", "a" if tree else "b", "c", (0.0, 0.3, 0.0), (0.3, 0.0, -0.4), (0.0, 1.0, 0.0)),
    ]
    robot = load_urdf(tmp_path, "chain", links, joints)
    assert robot.parents == ((-1, 0, 0) if tree else (-1, 0, 1))
    c = make_case(robot, pinocchio_model(robot), n=50)
    ref = pinocchio_derivatives(c.model, c.q, c.qd, c.qdd)
    for dtype in ("float64", "float32"):
        with jax.enable_x64(dtype == "float64"):
            tau, *ours = jax.jit(dyn.inverse_dynamics_derivatives)(robot, *(x.astype(dtype) for x in (c.q, c.qd, c.qdd)))
            assert tau.dtype == dtype and all(d.shape == (50, 3, 3) for d in ours)
            assert rel_err(tau, c.tau) <= TOL[dtype]
            assert max(rel_err(a, b) for a, b in zip(ours, ref)) <= (1e-10 if dtype == "float64" else 1e-4)


# ---------------------------------------------------------------- closed forms

G0 = 9.81  # Pinocchio's default gravity: (0, 0, -9.81)


@jax.jit
def closed_form_quantities(robot, q, qd, qdd):
    """G, M, tau and the position of the last frame, as compared with the closed forms."""
    tau, g, M = dynamics_all(robot, q, qd, qdd)
    return g, M, tau, dyn.forward_kinematics(robot, q, robot.frame_names[-1])[0]


def test_planar_two_link_closed_form(tmp_path):
    """Arm in the y-z plane, both joints about +x, links along +y: q = 0 is horizontal,
    positive q lifts the link towards +z. Textbook (Spong) formulas with angles from
    the horizontal."""
    m1, l1, lc1, I1 = 2.0, 0.7, 0.3, 0.05
    m2, l2, lc2, I2 = 1.5, 0.5, 0.2, 0.03
    links = {"base": None, "link1": (m1, (0, lc1, 0), (I1, 0, 0, 0.011, 0, 0.013)),
             "link2": (m2, (0, lc2, 0), (I2, 0, 0, 0.007, 0, 0.009)), "tip": None}
    joints = [("j1", "revolute", "base", "link1", (0, 0, 0.3), (0, 0, 0), (1, 0, 0)),
              ("j2", "revolute", "link1", "link2", (0, l1, 0), (0, 0, 0), (1, 0, 0)),
              ("tip_joint", "fixed", "link2", "tip", (0, l2, 0), (0, 0, 0), None)]
    robot = load_urdf(tmp_path, "planar2", links, joints)
    rng = np.random.default_rng(1)
    q, qd, qdd = (rng.uniform(-3, 3, (20, 2)) for _ in range(3))
    c1, c2, c12 = np.cos(q[:, 0]), np.cos(q[:, 1]), np.cos(q.sum(1))
    s1, s2, s12 = np.sin(q[:, 0]), np.sin(q[:, 1]), np.sin(q.sum(1))
    M11 = m1 * lc1**2 + m2 * (l1**2 + lc2**2 + 2 * l1 * lc2 * c2) + I1 + I2
    M12 = m2 * (lc2**2 + l1 * lc2 * c2) + I2
    M22 = np.full_like(M11, m2 * lc2**2 + I2)
    M = np.stack([np.stack([M11, M12], -1), np.stack([M12, M22], -1)], -2)
    g = np.stack([(m1 * lc1 + m2 * l1) * G0 * c1 + m2 * lc2 * G0 * c12, m2 * lc2 * G0 * c12], -1)
    h = m2 * l1 * lc2 * s2
    coriolis = np.stack([-h * (2 * qd[:, 0] * qd[:, 1] + qd[:, 1] ** 2), h * qd[:, 0] ** 2], -1)
    tau = np.einsum("nij,nj->ni", M, qdd) + coriolis + g
    tip = np.stack([np.zeros_like(c1), l1 * c1 + l2 * c12, 0.3 + l1 * s1 + l2 * s12], -1)
    with jax.enable_x64(True):
        ours = closed_form_quantities(robot, q, qd, qdd)
    for name, a, b in zip(("G", "M", "tau", "tip"), ours, (g, M, tau, tip)):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12, err_msg=name)


def test_pendulum_closed_form(tmp_path):
    """Link hanging along -z from a joint about +y: q = 0 hangs down,
    tau = (I + m l^2) qdd + m g l sin(q)."""
    m, l, I = 1.3, 0.4, 0.02
    links = {"base": None, "bob": (m, (0, 0, -l), (0.01, 0, 0, I, 0, 0.015))}
    joints = [("j", "revolute", "base", "bob", (0, 0, 1.0), (0, 0, 0), (0, 1, 0))]
    robot = load_urdf(tmp_path, "pendulum", links, joints)
    rng = np.random.default_rng(2)
    q, qd, qdd = (rng.uniform(-3, 3, (20, 1)) for _ in range(3))
    with jax.enable_x64(True):
        tau = dyn.inverse_dynamics(robot, q, qd, qdd)
    np.testing.assert_allclose(tau, (I + m * l**2) * qdd + m * G0 * l * np.sin(q), rtol=0, atol=1e-12)


# ---------------------------------------------------------------- jit / vmap / grad


@pytest.fixture(scope="module")
def ur5_case() -> Case:
    robot = tg.load_robot("ur5")
    return make_case(robot, pinocchio_model(robot), n=6, seed=10)


@pytest.mark.parametrize("dtype", ["float64", "float32"])
def test_jit_vmap_and_batch_shape(ur5_case, dtype):
    """Leading batch (2, 3, n) and nested vmap over it, under jit, give Pinocchio's torques."""
    c = ur5_case
    with jax.enable_x64(dtype == "float64"):
        q, qd, qdd = (x.reshape(2, 3, -1).astype(dtype) for x in (c.q, c.qd, c.qdd))
        batched = jax.jit(dyn.inverse_dynamics)(c.robot, q, qd, qdd)
        mapped = jax.jit(jax.vmap(jax.vmap(lambda *x: dyn.inverse_dynamics(c.robot, *x))))(q, qd, qdd)
        for tau in (batched, mapped):
            assert tau.shape == (2, 3, c.robot.n) and tau.dtype == np.dtype(dtype)
            assert rel_err(tau, c.tau.reshape(2, 3, -1), batch_ndim=2) <= TOL[dtype]


@pytest.mark.parametrize("dtype", ["float64", "float32"])
def test_grad_wrt_q_and_mass(ur5_case, dtype):
    """jit(vmap(grad)) of the power-like scalar w . tau, wrt q and wrt the body masses (payload).

    d/dq is (dtau/dq)^T w from Pinocchio's computeRNEADerivatives. tau is affine in
    each body mass (com and com-inertia fixed), so d/dm_i equals Pinocchio's exact
    difference w . (tau(m + e_i) - tau(m)).
    """
    c = ur5_case
    w = np.random.default_rng(3).normal(size=c.q.shape)
    data = c.model.createData()
    ref_q = np.array([np.array(pin.computeRNEADerivatives(c.model, data, *x)[0]).T @ wi
                      for *x, wi in zip(c.q, c.qd, c.qdd, w)])
    ref_m = np.zeros_like(w)
    for i in range(c.robot.n):
        model = c.model.copy()
        body = model.inertias[i + 1]
        model.inertias[i + 1] = pin.Inertia(body.mass + 1.0, body.lever, body.inertia)
        ref_m[:, i] = [wk @ pin.rnea(model, data, *x) for *x, wk in zip(c.q, c.qd, c.qdd, w)]
    ref_m -= np.einsum("ni,ni->n", w, c.tau)[:, None]

    def power(q, qd, qdd, w, mass):
        return jnp.dot(dyn.inverse_dynamics(dataclasses.replace(c.robot, mass=mass), q, qd, qdd), w)

    with jax.enable_x64(dtype == "float64"):
        grad = jax.jit(jax.vmap(jax.grad(power, argnums=(0, 4)), in_axes=(0, 0, 0, 0, None)))
        d_q, d_m = grad(*(x.astype(dtype) for x in (c.q, c.qd, c.qdd, w, c.robot.mass)))
        assert d_q.dtype == d_m.dtype == np.dtype(dtype)
        errs = dict(q=rel_err(d_q, ref_q), mass=rel_err(d_m, ref_m))
    print(f"ur5 {dtype} grad max rel err: " + ", ".join(f"{k} {v:.1e}" for k, v in errs.items()))
    assert max(errs.values()) <= TOL[dtype], errs


def test_import_does_not_enable_x64():
    """Importing the package (and building a robot) leaves jax_enable_x64 off."""
    code = ("import jax, jax.numpy as jnp, totgc_jax, totgc_jax.robot.dynamics; "
            "totgc_jax.load_robot('ur5'); "
            "assert not jax.config.jax_enable_x64 and jnp.ones(1).dtype == jnp.float32")
    env = {k: v for k, v in os.environ.items() if k != "JAX_ENABLE_X64"}
    result = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    assert not jax.config.jax_enable_x64
