"""The robot model: an immutable JAX pytree of a serial/tree kinematic chain.

Built from a Pinocchio model (which has already merged fixed joints into their
parent bodies). Joint i (0-based, Pinocchio order without the universe) sits at
``placement_R[i], placement_p[i]`` in its parent joint's frame (parent -1: the
base), moves about/along ``axis[i]`` and carries a body of ``mass[i]`` (kg) with
centre of mass ``com[i]`` (m, joint frame) and rotational inertia ``inertia[i]``
(kg m^2, about the centre of mass, joint frame).

Array leaves are kept as float64 NumPy arrays; the dynamics functions cast them
to the dtype of their inputs, so the same robot serves float32 and float64.
"""
from __future__ import annotations

import dataclasses
from typing import Optional

import numpy as np
import jax

REVOLUTE = "revolute"
PRISMATIC = "prismatic"


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True, eq=False)
class Robot:
    """Rigid-body model of an n-joint arm, an immutable JAX pytree; build it with `load_robot`.

    Joint i (0-based, in Pinocchio's order; ``joint_names`` lists it) sits at
    ``placement_R[i]``, ``placement_p[i]`` (m) in its parent joint's frame, moves about or
    along the unit ``axis[i]`` and carries a body of ``mass[i]`` (kg) with centre of mass
    ``com[i]`` (m, joint frame) and rotational inertia ``inertia[i]`` (kg m^2, about the centre
    of mass). ``position_lower/upper`` (rad or m), ``velocity_limit`` (rad/s or m/s) and
    ``effort_limit`` (N m or N) are the URDF's, each (n,). The arrays are pytree leaves, so
    gradients with respect to e.g. a payload's mass work; names and tree structure are static.

    The methods take joint arrays of shape (..., n) in the dtype of the inputs (float32 or
    float64): `inverse_dynamics`, `gravity`, `mass_matrix`, `forward_kinematics`.
    """

    # array leaves (differentiable)
    placement_R: np.ndarray  # (n, 3, 3)
    placement_p: np.ndarray  # (n, 3) m
    axis: np.ndarray  # (n, 3) unit vectors
    mass: np.ndarray  # (n,) kg
    com: np.ndarray  # (n, 3) m
    inertia: np.ndarray  # (n, 3, 3) kg m^2, about the com
    gravity_vector: np.ndarray  # (3,) m/s^2, in the base frame
    frame_R: np.ndarray  # (F, 3, 3) frame rotation in its parent joint's frame
    frame_p: np.ndarray  # (F, 3) m
    position_lower: np.ndarray  # (n,) URDF limits (rad or m)
    position_upper: np.ndarray  # (n,)
    velocity_limit: np.ndarray  # (n,) rad/s or m/s
    effort_limit: np.ndarray  # (n,) N m or N
    # static structure
    joint_names: tuple = dataclasses.field(metadata=dict(static=True))
    joint_types: tuple = dataclasses.field(metadata=dict(static=True))
    parents: tuple = dataclasses.field(metadata=dict(static=True))
    frame_names: tuple = dataclasses.field(metadata=dict(static=True))
    frame_parents: tuple = dataclasses.field(metadata=dict(static=True))
    name: str = dataclasses.field(default="robot", metadata=dict(static=True))
    urdf_path: Optional[str] = dataclasses.field(default=None, metadata=dict(static=True))
    locked: tuple = dataclasses.field(default=(), metadata=dict(static=True))

    @property
    def n(self) -> int:
        """Number of actuated joints."""
        return len(self.joint_names)

    # Thin methods: the algorithms live in totgc_jax.robot.dynamics.
    def inverse_dynamics(self, q, qd, qdd):
        """Joint torques tau = M(q) qdd + C(q, qd) qd + G(q), N m, shape (..., n).

        q (rad), qd (rad/s), qdd (rad/s^2) broadcast to (..., n); jit- and vmap-able.
        """
        from .dynamics import inverse_dynamics

        return inverse_dynamics(self, q, qd, qdd)

    def gravity(self, q):
        """Gravity torque G(q) in N m, shape (..., n), for q (..., n) in rad."""
        from .dynamics import gravity

        return gravity(self, q)

    def mass_matrix(self, q):
        """Joint-space mass matrix M(q) in kg m^2, shape (..., n, n), for q (..., n) in rad."""
        from .dynamics import mass_matrix

        return mass_matrix(self, q)

    def forward_kinematics(self, q, frame):
        """Pose of ``frame`` (a URDF link or joint name, or a joint index) in the base frame.

        Returns (position (..., 3) in m, rotation matrix (..., 3, 3)) for q (..., n) in rad.
        """
        from .dynamics import forward_kinematics

        return forward_kinematics(self, q, frame)

    @property
    def tool_frame(self) -> str:
        """The frame a payload and the tool-speed limit default to: the URDF's last frame (``tool0`` on the UR arms)."""
        return self.frame_names[-1]

    def with_payload(self, mass, com=(0.0, 0.0, 0.0), inertia=None, frame: Optional[str] = None) -> "Robot":
        """This robot with a rigid payload attached to ``frame`` (default `tool_frame`).

        mass in kg; com (3,) its centre of mass in m and inertia (3, 3) in kg m^2 about that centre
        (None: a point mass), both in the frame's axes. The payload is merged into the body of the
        frame's parent joint (parallel-axis theorem); differentiable in mass, com and inertia.
        Raises `PayloadError` (a ValueError) for a negative or non-finite mass or an unknown frame.
        """
        from .payload import Payload, attach

        return attach(self, Payload(mass, com, inertia, frame))

    def __repr__(self) -> str:
        return f"Robot({self.name!r}, n={self.n}, joints={list(self.joint_names)})"


_AXES = {"X": (1.0, 0.0, 0.0), "Y": (0.0, 1.0, 0.0), "Z": (0.0, 0.0, 1.0)}


def _joint_kind(jmodel) -> tuple[str, np.ndarray]:
    """(type, axis) of a Pinocchio joint model; raises for unsupported joints."""
    short = jmodel.shortname()  # e.g. JointModelRZ, JointModelPrismaticUnaligned
    kind = short.replace("JointModel", "")
    if kind in ("RX", "RY", "RZ"):
        return REVOLUTE, np.array(_AXES[kind[1]])
    if kind in ("PX", "PY", "PZ"):
        return PRISMATIC, np.array(_AXES[kind[1]])
    if kind == "RevoluteUnaligned":
        return REVOLUTE, np.asarray(jmodel.extract().axis, dtype=float)
    if kind == "PrismaticUnaligned":
        return PRISMATIC, np.asarray(jmodel.extract().axis, dtype=float)
    raise ValueError(
        f"unsupported joint type {short!r} (only 1-DOF revolute and prismatic joints are supported; "
        "continuous joints with nq=2 and floating bases are not)"
    )


def robot_from_pinocchio(model, name: str = "robot", urdf_path: Optional[str] = None, locked: tuple = ()) -> Robot:
    """Build a `Robot` from a Pinocchio ``Model`` with only 1-DOF joints."""
    if model.nq != model.nv:
        raise ValueError(f"model {name!r} has nq={model.nq} != nv={model.nv}: only 1-DOF joints are supported")
    n = model.njoints - 1
    types, axes = zip(*[_joint_kind(model.joints[i]) for i in range(1, n + 1)]) if n else ((), ())
    placements = [model.jointPlacements[i] for i in range(1, n + 1)]
    inertias = [model.inertias[i] for i in range(1, n + 1)]
    frames = list(model.frames)
    return Robot(
        placement_R=np.array([p.rotation for p in placements]).reshape(n, 3, 3),
        placement_p=np.array([p.translation for p in placements]).reshape(n, 3),
        axis=np.array(axes, dtype=float).reshape(n, 3),
        mass=np.array([I.mass for I in inertias], dtype=float),
        com=np.array([I.lever for I in inertias]).reshape(n, 3),
        inertia=np.array([I.inertia for I in inertias]).reshape(n, 3, 3),
        gravity_vector=np.array(model.gravity.linear, dtype=float),
        frame_R=np.array([f.placement.rotation for f in frames]).reshape(-1, 3, 3),
        frame_p=np.array([f.placement.translation for f in frames]).reshape(-1, 3),
        position_lower=np.array(model.lowerPositionLimit, dtype=float),
        position_upper=np.array(model.upperPositionLimit, dtype=float),
        velocity_limit=np.array(model.velocityLimit, dtype=float),
        effort_limit=np.array(model.effortLimit, dtype=float),
        joint_names=tuple(model.names[i] for i in range(1, n + 1)),
        joint_types=tuple(types),
        parents=tuple(int(model.parents[i]) - 1 for i in range(1, n + 1)),
        frame_names=tuple(f.name for f in frames),
        frame_parents=tuple(int(f.parentJoint) - 1 for f in frames),
        name=name,
        urdf_path=urdf_path,
        locked=tuple(locked),
    )
