"""Rigid payloads: one attached to a frame of the robot (`Robot.with_payload`), or one per segment
of a path (`LoadedRobot`, what `tg.plan(..., payload=...)` plans with).

A payload is a rigid body of ``mass`` (kg) with its centre of mass ``com`` (m) and rotational
inertia ``inertia`` (kg m^2, about the centre of mass), both in the axes of the frame it is attached
to (the tool frame by default: the URDF's last frame, ``tool0`` on the UR arms). Attaching it merges
it into the body of the frame's parent joint: masses add, the centre of mass is the mass-weighted
mean, and the inertia about the new centre of mass follows from the parallel-axis theorem. Rigid-body
dynamics sees the two bodies and the merged one alike. The merge is written in JAX and NumPy alike
and is differentiable in mass, centre of mass and inertia.

A path's payloads: one entry per segment (segment i runs from waypoint i-1 to waypoint i), a
`Payload` or None for an empty gripper. A package picked at waypoint k and placed at waypoint j
rides on segments k+1..j; the robot holds segment 1's payload while it rests at the start pose and
segment N's at the end pose.
"""
from __future__ import annotations

import dataclasses
import json
import math
import os
from typing import Any, Optional, Sequence, Union

import numpy as np
import jax
import jax.numpy as jnp

from .model import Robot


class PayloadError(ValueError):
    """A payload that is malformed or does not fit the robot or the path."""


def tool_frame(robot: Robot) -> str:
    """The default frame of a payload and of the tool-speed limit: the URDF's last frame."""
    return robot.frame_names[-1]


def _as_float_array(x, label: str, shape: tuple):
    """Lists, Python numbers and numeric NumPy arrays become float64 arrays of ``shape`` (checked); anything
    else (JAX arrays, tracers, the leaves JAX puts in a pytree: bools, None, axis specs) passes through and is
    checked by `Payload.validate`."""
    if isinstance(x, str):
        raise PayloadError(f"payload {label} must be numbers, got {x!r}")
    if isinstance(x, bool) or not (isinstance(x, (list, tuple, float, int))
                                   or (isinstance(x, np.ndarray) and x.dtype.kind in "iuf")):
        return x
    try:
        a = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError, OverflowError):
        raise PayloadError(f"payload {label} must be numbers, got {str(x)[:60]}") from None
    if a.shape != shape:
        raise PayloadError(f"payload {label} must have shape {shape}, got {a.shape}")
    return a


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True, eq=False)
class Payload:
    """A rigid payload: ``mass`` (kg), centre of mass ``com`` (3,) in m and ``inertia`` (3, 3) in
    kg m^2 about the centre of mass (None: a point mass), both in the axes of ``frame`` (a frame
    name of the URDF; None: the tool frame, the URDF's last frame). A JAX pytree: gradients with
    respect to mass, centre of mass and inertia work.
    """

    mass: Any
    com: Any = (0.0, 0.0, 0.0)
    inertia: Any = None
    frame: Optional[str] = dataclasses.field(default=None, metadata=dict(static=True))

    def __post_init__(self):
        object.__setattr__(self, "mass", _as_float_array(self.mass, "mass", ()))
        object.__setattr__(self, "com", _as_float_array(self.com, "centre of mass", (3,)))
        if self.inertia is not None:
            object.__setattr__(self, "inertia", _as_float_array(self.inertia, "inertia", (3, 3)))
        if self.frame is not None and not isinstance(self.frame, str):
            raise PayloadError(f"payload frame must be a frame name, got {self.frame!r}")

    def validate(self, robot: Optional[Robot] = None) -> None:
        """Raise `PayloadError` unless mass >= 0, every value finite, the inertia symmetric with
        non-negative principal moments, and (with ``robot``) the frame one of the robot's, moved by a joint."""
        if any(isinstance(a, jax.core.Tracer) for a in jax.tree_util.tree_leaves(self)):
            return
        for label, a in (("mass", self.mass), ("centre of mass", self.com), ("inertia", self.inertia)):
            if isinstance(a, bool) or (a is None and label != "inertia"):
                raise PayloadError(f"payload {label} must be numbers, got {a!r}")
        m = np.asarray(self.mass, dtype=np.float64)
        if not np.isfinite(m) or m < 0.0:
            raise PayloadError(f"payload mass must be a finite number >= 0 kg, got {float(m)}")
        if not np.all(np.isfinite(np.asarray(self.com, dtype=np.float64))):
            raise PayloadError(f"payload centre of mass must be finite, got {np.asarray(self.com).tolist()}")
        if self.inertia is not None:
            I = np.asarray(self.inertia, dtype=np.float64)
            if not np.all(np.isfinite(I)):
                raise PayloadError("payload inertia must be finite")
            if np.abs(I - I.T).max() > 1e-9 * max(1.0, np.abs(I).max()):
                raise PayloadError("payload inertia must be a symmetric 3x3 matrix")
            if np.linalg.eigvalsh(I).min() < -1e-12 * max(1.0, np.abs(I).max()):
                raise PayloadError("payload inertia must have non-negative principal moments")
        if robot is not None:
            _parent(robot, self.frame)

    def to_dict(self) -> dict:
        """The JSON object of docs/files.md (without ``segments``)."""
        out = {"mass": float(self.mass), "com": np.asarray(self.com, dtype=float).tolist()}
        if self.inertia is not None:
            out["inertia"] = np.asarray(self.inertia, dtype=float).tolist()
        if self.frame is not None:
            out["frame"] = self.frame
        return out

    @classmethod
    def from_dict(cls, d, label: str = "payload") -> "Payload":
        """A payload from ``{"mass": kg, "com": [x, y, z], "inertia": [[...], ...], "frame": name}``
        (com, inertia and frame optional)."""
        if not isinstance(d, dict):
            raise PayloadError(f"{label} must be a JSON object, got {type(d).__name__}")
        unknown = [k for k in d if k not in ("mass", "com", "inertia", "frame", "segments")]
        if unknown:
            raise PayloadError(f"unknown key(s) {', '.join(map(repr, unknown))} in {label}; "
                               "allowed: mass, com, inertia, frame, segments")
        if "mass" not in d:
            raise PayloadError(f"{label} has no 'mass'")
        for k in ("mass", "com", "inertia"):
            if _has_text(d.get(k)):
                raise PayloadError(f"{label} {k} must be numbers, got {d[k]!r:.60}")
        p = cls(d["mass"], d.get("com", (0.0, 0.0, 0.0)), d.get("inertia"), d.get("frame"))
        p.validate()
        return p


def _has_text(x) -> bool:
    if isinstance(x, (str, bool)):
        return True
    return isinstance(x, (list, tuple)) and any(_has_text(v) for v in x)


def _parent(robot: Robot, frame: Optional[str]) -> tuple[int, int]:
    """(frame index, parent joint index) of a payload frame; PayloadError for an unknown or fixed frame."""
    name = tool_frame(robot) if frame is None else frame
    if name not in robot.frame_names:
        raise PayloadError(f"unknown frame {name!r} of robot {robot.name}; frames: {', '.join(robot.frame_names)}")
    k = robot.frame_names.index(name)
    j = robot.frame_parents[k]
    if j < 0:
        raise PayloadError(f"frame {name!r} of robot {robot.name} is fixed to the base: a payload there does not move")
    return k, j


def _skew_sq(xp, d):
    """|d|^2 I - d d^T (the parallel-axis term per unit mass), (..., 3, 3)."""
    eye = xp.eye(3, dtype=d.dtype)
    return xp.sum(d * d, axis=-1)[..., None, None] * eye - d[..., :, None] * d[..., None, :]


def merged_body(xp, robot: Robot, payload: Payload, dtype=np.float64):
    """(joint j, mass, com (3,), inertia (3, 3)) of joint j's body with ``payload`` merged in, in the
    joint's frame. xp: jax.numpy or numpy."""
    k, j = _parent(robot, payload.frame)
    R = xp.asarray(robot.frame_R[k], dtype)
    p = xp.asarray(robot.frame_p[k], dtype)
    m2 = xp.asarray(payload.mass, dtype)
    c2 = p + R @ xp.asarray(payload.com, dtype)
    I2 = xp.zeros((3, 3), dtype) if payload.inertia is None else R @ xp.asarray(payload.inertia, dtype) @ R.T
    m1 = xp.asarray(robot.mass[j], dtype)
    c1 = xp.asarray(robot.com[j], dtype)
    I1 = xp.asarray(robot.inertia[j], dtype)
    m = m1 + m2
    safe = xp.where(m > 0, m, 1.0)
    c = (m1 * c1 + m2 * c2) / safe
    I = I1 + m1 * _skew_sq(xp, c1 - c) + I2 + m2 * _skew_sq(xp, c2 - c)
    return j, m, c, I


def _replace_row(xp, a, j, row):
    return xp.stack([row if i == j else a[i] for i in range(a.shape[0])])


def attach(robot: Robot, payload: Payload) -> Robot:
    """``robot`` with ``payload`` merged into the body of its frame's parent joint (see the module docstring)."""
    payload.validate(robot)
    traced = any(isinstance(a, (jax.Array, jax.core.Tracer)) for a in jax.tree_util.tree_leaves((robot, payload)))
    xp = jnp if traced else np
    dt = jnp.result_type(*[jnp.asarray(a).dtype for a in jax.tree_util.tree_leaves(payload)] + [float]) if traced \
        else np.float64
    j, m, c, I = merged_body(xp, robot, payload, dt)
    mass, com, inertia = (xp.asarray(a, dt) for a in (robot.mass, robot.com, robot.inertia))
    return dataclasses.replace(robot, mass=_replace_row(xp, mass, j, m), com=_replace_row(xp, com, j, c),
                               inertia=_replace_row(xp, inertia, j, I))


# ----------------------------------------------------------------------------- one payload per segment


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True, eq=False)
class LoadedRobot:
    """A robot that carries ``payloads[i]`` (a `Payload` or None) on segment i of a path.

    What the planner, the certifier and the trajectory's torque use in place of the bare robot when
    a path carries a payload; a JAX pytree (gradients reach the payloads' masses). ``n``,
    ``joint_names`` and ``name`` are the robot's.
    """

    robot: Robot
    payloads: tuple

    @property
    def n(self) -> int:
        return self.robot.n

    @property
    def N(self) -> int:
        """Number of segments."""
        return len(self.payloads)

    @property
    def joint_names(self) -> tuple:
        return self.robot.joint_names

    @property
    def name(self) -> str:
        return self.robot.name

    def segment_robot(self, i: int) -> Robot:
        """The robot with segment i's payload attached (0-based)."""
        p = self.payloads[i]
        return self.robot if p is None else attach(self.robot, p)

    def segment_parameters(self, dtype):
        """Inertial parameters of every segment: mass (N, n), com (N, n, 3), inertia (N, n, 3, 3), JAX."""
        robots = [self.segment_robot(i) for i in range(self.N)]
        return tuple(jnp.stack([jnp.asarray(getattr(r, f), dtype) for r in robots]) for f in ("mass", "com", "inertia"))


def base_robot(robot) -> Robot:
    """The bare `Robot` of a Robot or a LoadedRobot."""
    return robot.robot if isinstance(robot, LoadedRobot) else robot


def segment_payloads(payload, N: int) -> tuple:
    """Normalise ``payload`` to one entry per segment: None (no payload anywhere) -> (None,) * N;
    a `Payload` -> that payload on every segment; a sequence of N entries, each a Payload, a dict
    of `Payload.from_dict` or None."""
    if payload is None:
        return (None,) * N
    if isinstance(payload, (Payload, dict)):
        payload = [payload] * N
    if isinstance(payload, (str, bytes)) or not isinstance(payload, Sequence):
        raise PayloadError(f"payload must be a Payload, or a list of one Payload or None per segment, got "
                           f"{type(payload).__name__}")
    if len(payload) != N:
        raise PayloadError(f"payload has {len(payload)} entries but the path has {N} segments (one per segment)")
    out = []
    for i, p in enumerate(payload):
        if isinstance(p, dict):
            p = Payload.from_dict(p, f"payload of segment {i + 1}")
        if p is not None and not isinstance(p, Payload):
            raise PayloadError(f"payload of segment {i + 1} must be a Payload or None, got {type(p).__name__}")
        out.append(p)
    return tuple(out)


def load(robot: Robot, payload, N: int):
    """The robot that plans a path of N segments with ``payload`` (see `segment_payloads`): ``robot``
    itself when no segment carries one, else a `LoadedRobot`. Raises `PayloadError`."""
    if isinstance(robot, LoadedRobot):
        if payload is not None:
            raise PayloadError("the robot already carries payloads: pass them once")
        if robot.N != N:
            raise PayloadError(f"the robot carries payloads for {robot.N} segments, the path has {N}")
        return robot
    payloads = segment_payloads(payload, N)
    for i, p in enumerate(payloads):
        if p is not None:
            try:
                p.validate(robot)
            except PayloadError as e:
                raise PayloadError(f"segment {i + 1}: {e}") from None
    if all(p is None for p in payloads):
        return robot
    return LoadedRobot(robot, payloads)


def interval_segments(waypoint_index, M: int) -> np.ndarray:
    """(M,) segment (0-based) of every interval of a trajectory whose waypoints sit at ``waypoint_index``."""
    return np.clip(np.searchsorted(np.asarray(waypoint_index), np.arange(M), side="right") - 1, 0,
                   len(waypoint_index) - 2)


def torques(robot, q, qd, qdd):
    """Inverse dynamics (JAX) of states with a leading interval axis, in segment order, equal intervals
    per segment: q, qd, qdd (M, ..., n); interval k uses the payload of its segment. A bare Robot
    gives ``inverse_dynamics``; a LoadedRobot evaluates every segment with its own inertial
    parameters in one vmapped call (the same Newton-Euler code)."""
    from .dynamics import inverse_dynamics

    return _per_segment(inverse_dynamics, robot, q, qd, qdd)


def torque_derivatives(robot, q, qd, qdd):
    """`torques` and their Jacobians in q, qd and qdd (``dynamics.inverse_dynamics_derivatives``):
    tau (M, ..., n) and three (M, ..., n, n), each segment's with its payload."""
    from .dynamics import inverse_dynamics_derivatives

    return _per_segment(inverse_dynamics_derivatives, robot, q, qd, qdd)


def _per_segment(fn, robot, q, qd, qdd):
    """fn(robot, q, qd, qdd) of states (M, ..., n) with a leading interval axis, a LoadedRobot's
    segments each with its own inertial parameters (one vmapped call); its outputs (M, ...)."""
    if not isinstance(robot, LoadedRobot):
        return fn(robot, q, qd, qdd)
    q, qd, qdd = jnp.broadcast_arrays(q, qd, qdd)
    N, M = robot.N, q.shape[0]
    split = lambda a: a.reshape((N, M // N) + a.shape[1:])
    mass, com, inertia = robot.segment_parameters(q.dtype)
    base = robot.robot

    def one(m, c, I, q, qd, qdd):
        return fn(dataclasses.replace(base, mass=m, com=c, inertia=I), q, qd, qdd)

    out = jax.vmap(one)(mass, com, inertia, split(q), split(qd), split(qdd))
    return jax.tree_util.tree_map(lambda a: a.reshape((M,) + a.shape[2:]), out)


def rest_gravity(robot, W):
    """Gravity torque (2, n) at the start pose W[0] (holding segment 1's payload) and the end pose
    W[-1] (holding segment N's), JAX."""
    from .dynamics import gravity

    if not isinstance(robot, LoadedRobot):
        return gravity(robot, jnp.stack([W[0], W[-1]]))
    return jnp.stack([gravity(robot.segment_robot(0), W[0]), gravity(robot.segment_robot(robot.N - 1), W[-1])])


def torques64(robot, segments, q, qd, qdd) -> np.ndarray:
    """Float64 NumPy inverse dynamics of states (K, ..., n) whose entry k belongs to segment ``segments[k]``."""
    from .dynamics import inverse_dynamics64

    if not isinstance(robot, LoadedRobot):
        return inverse_dynamics64(robot, q, qd, qdd)
    q, qd, qdd = np.broadcast_arrays(*[np.asarray(x, dtype=np.float64) for x in (q, qd, qdd)])
    segments = np.asarray(segments)
    out = np.empty(q.shape)
    for i in np.unique(segments):
        at = segments == i
        out[at] = inverse_dynamics64(segment_robot64(robot, int(i)), q[at], qd[at], qdd[at])
    return out


def segment_robot64(robot, i: int) -> Robot:
    """Segment i's robot (0-based; with its payload when ``robot`` is a LoadedRobot) with float64
    NumPy parameters, for the NumPy and CasADi code."""
    r = robot.segment_robot(i) if isinstance(robot, LoadedRobot) else robot
    return jax.tree_util.tree_map(lambda a: np.asarray(a, dtype=np.float64), r)


# ----------------------------------------------------------------------------- files


def payloads_to_list(payloads: Sequence) -> list:
    """The JSON list of docs/files.md: one object per distinct payload with the 1-based ``segments`` carrying it."""
    groups = []
    for i, p in enumerate(payloads):
        if p is None:
            continue
        d = p.to_dict()
        for g in groups:
            if {k: v for k, v in g.items() if k != "segments"} == d:
                g["segments"].append(i + 1)
                break
        else:
            groups.append({**d, "segments": [i + 1]})
    return groups


def payloads_from_json_value(value, N: int, source: str = "payload") -> tuple:
    """One entry per segment from the JSON of docs/files.md: an object, or a list of objects, each a
    payload with ``"segments"`` (1-based segment numbers carrying it). Raises `PayloadError`."""
    items = value if isinstance(value, list) else [value]
    out = [None] * N
    for k, d in enumerate(items):
        label = f"{source}: payload {k + 1}" if len(items) > 1 else source
        p = Payload.from_dict(d, label)
        segs = d.get("segments")
        if segs is None:
            raise PayloadError(f"{label} has no 'segments' (the 1-based segments that carry it, e.g. [2])")
        if not isinstance(segs, list) or not segs or any(isinstance(s, bool) or not isinstance(s, int) for s in segs):
            raise PayloadError(f"{label}: 'segments' must be a non-empty list of segment numbers, got {segs!r:.60}")
        for s in segs:
            if not 1 <= s <= N:
                raise PayloadError(f"{label}: segment {s} does not exist (the path has segments 1..{N})")
            if out[s - 1] is not None:
                raise PayloadError(f"{label}: segment {s} already carries a payload")
            out[s - 1] = p
    return tuple(out)


def payloads_from_json(path: Union[str, os.PathLike], N: int) -> tuple:
    """Read a payload JSON file (docs/files.md) for a path of N segments; `PayloadError` names the file."""
    source = os.fspath(path)
    try:
        with open(path, encoding="utf-8") as f:
            value = json.load(f, parse_constant=lambda c: math.nan)
    except OSError as e:
        raise PayloadError(f"payload file {source}: cannot be read ({e.strerror or e})") from None
    except (json.JSONDecodeError, UnicodeDecodeError, RecursionError) as e:
        raise PayloadError(f"payload file {source}: not valid JSON ({e})") from None
    try:
        return payloads_from_json_value(value, N, f"payload file {source}")
    except PayloadError as e:
        msg = str(e)
        raise PayloadError(msg if msg.startswith("payload file") else f"payload file {source}: {msg}") from None
