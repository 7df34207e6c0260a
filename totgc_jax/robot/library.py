"""Built-in robots and URDF loading.

URDFs come from the PyPI package ``example-robot-data`` (a cmeel wheel that
installs them as data under ``cmeel.prefix/share/example-robot-data/robots``).
We locate the files through the installed distribution's metadata rather than
through ``example-robot-data-loaders``: that package pins example-robot-data to
one old release and pulls in loaders we do not need (meshes are never loaded:
``pin.buildModelFromUrdf`` reads only the kinematic and inertial tags).
"""
from __future__ import annotations

import importlib.metadata
import os
from pathlib import Path
from typing import Mapping, Optional, Sequence

from .model import Robot, robot_from_pinocchio

#: built-in name -> (path inside example-robot-data's robots folder, joints kept or None for all)
BUILTIN = {
    "ur5": ("ur_description/urdf/ur5_robot.urdf", None),
    "ur10": ("ur_description/urdf/ur10_robot.urdf", None),
    "panda": ("panda_description/urdf/panda.urdf", tuple(f"panda_joint{i}" for i in range(1, 8))),
    "xarm7": ("xarm_description/urdf/xarm7.urdf", None),
}


def robots_dir() -> Path:
    """Folder of example-robot-data's robot descriptions."""
    try:
        dist = importlib.metadata.distribution("example-robot-data")
    except importlib.metadata.PackageNotFoundError as e:  # pragma: no cover - dependency of the package
        raise RuntimeError("the package 'example-robot-data' is not installed (pip install example-robot-data)") from e
    path = Path(str(dist.locate_file("cmeel.prefix/share/example-robot-data/robots")))
    if not path.is_dir():  # pragma: no cover
        raise RuntimeError(f"example-robot-data is installed but its robots folder is missing: {path}")
    return path


def builtin_urdf(name: str) -> Path:
    """Path of a built-in robot's URDF."""
    if name not in BUILTIN:
        raise ValueError(f"unknown robot {name!r}: built-in robots are {', '.join(BUILTIN)}, or give a path to a URDF")
    return robots_dir() / BUILTIN[name][0]


def load_robot(
    name_or_path: str,
    joints: Optional[Sequence[str]] = None,
    locked: Optional[Mapping[str, float]] = None,
) -> Robot:
    """Load a robot by built-in name or from a URDF file.

    Args:
        name_or_path: ``"ur5"``, ``"ur10"``, ``"panda"`` (its 7 arm joints), ``"xarm7"``, or
            the path of a URDF with 1-DOF revolute or prismatic joints.
        joints: names of the joints to keep (default: all, or the 7 arm joints for
            ``panda``); every other joint is locked and its body merged into its parent.
        locked: value (rad or m) at which each locked joint is held; default 0 when 0
            is inside the joint's limits, else the middle of its range.

    Returns:
        The `Robot`: n joints in Pinocchio's order (``robot.joint_names``), SI units.

    Raises:
        ValueError: an unknown name, a missing or unparsable URDF, an unsupported joint.
    """
    import pinocchio as pin

    name_or_path = os.fspath(name_or_path)
    if name_or_path in BUILTIN:
        path, default_joints = builtin_urdf(name_or_path), BUILTIN[name_or_path][1]
        name = name_or_path
        joints = default_joints if joints is None else joints
    else:
        path = Path(name_or_path)
        if path.suffix.lower() != ".urdf" and not path.exists():
            builtin_urdf(name_or_path)  # raises the "unknown robot" error
        if not path.is_file():
            raise ValueError(f"URDF file not found: {path}")
        name = path.stem
    try:
        model = pin.buildModelFromUrdf(str(path))
    except Exception as e:  # Pinocchio raises a plain RuntimeError/ValueError
        raise ValueError(f"cannot parse URDF {path}: {e}") from None
    names = list(model.names)[1:]
    locked = dict(locked or {})
    keep = names if joints is None else list(joints)
    unknown = [j for j in keep + list(locked) if j not in names]
    if unknown:
        raise ValueError(f"unknown joint(s) {unknown} in {path.name}; joints are {names}")
    locked_values = []
    q_ref = pin.neutral(model)
    for jname in (j for j in names if j not in keep):
        iq = model.idx_qs[model.getJointId(jname)]
        lo, hi = model.lowerPositionLimit[iq], model.upperPositionLimit[iq]
        value = float(locked.get(jname, 0.0 if lo <= 0.0 <= hi else 0.5 * (lo + hi)))
        if not lo <= value <= hi:
            raise ValueError(f"locked value {value} of joint {jname!r} is outside its limits [{lo}, {hi}]")
        q_ref[iq] = value
        locked_values.append((jname, value))
    if locked_values:
        model = pin.buildReducedModel(model, [model.getJointId(j) for j, _ in locked_values], q_ref)
    return robot_from_pinocchio(model, name=name, urdf_path=str(path), locked=tuple(locked_values))


def pinocchio_model(robot: Robot):
    """The Pinocchio model the robot was built from (same joint locking), for references."""
    import pinocchio as pin

    model = pin.buildModelFromUrdf(robot.urdf_path)
    if robot.locked:
        q_ref = pin.neutral(model)
        for jname, value in robot.locked:
            q_ref[model.idx_qs[model.getJointId(jname)]] = value
        model = pin.buildReducedModel(model, [model.getJointId(j) for j, _ in robot.locked], q_ref)
    return model
