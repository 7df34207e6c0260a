"""Actuator limits and their JSON file (docs/limits.md).

Peaks are symmetric, ``|x(t)| <= peak`` per joint: velocity (rad/s), acceleration
(rad/s^2), torque (N m); positions lie in ``[lower, upper]`` (rad, m for prismatic
joints). Continuous limits bound the RMS of velocity and torque over the whole
trajectory (key ``"whole"``) and over every window of a given length in seconds
(key: the length as a decimal string, e.g. ``"2.0"``).

`Limits` is a JAX pytree: every array is a leaf (so ``jax.grad`` works
with respect to limit values) and the keys of the RMS dicts are tree structure.
"""
from __future__ import annotations

import dataclasses
import json
import math
import os
from typing import Mapping, Optional, Sequence, Union

import jax
import numpy as np

from .robot.dynamics import inverse_dynamics64
from .robot.model import Robot
from .robot.payload import base_robot

WHOLE = "whole"
#: acceleration peak used by `Limits.default`, rad/s^2
DEFAULT_ACCELERATION = 10.0
#: continuous/peak ratios used by `Limits.default` (typical servo ratios, no vendor's data)
DEFAULT_VELOCITY_RMS = {WHOLE: 0.6, "2.0": 0.85}
DEFAULT_TORQUE_RMS = {WHOLE: 0.6, "2.0": 0.8}
_KINDS = ("velocity", "torque")

PathLike = Union[str, os.PathLike]


class LimitsError(ValueError):
    """Limits that are malformed, inconsistent, or cannot hold the robot at rest."""


def rms_key(key: Union[str, float]) -> str:
    """Canonical RMS key: ``"whole"``, or a positive finite window length in s as ``repr(float)`` (``"2.0"``)."""
    if key == WHOLE:
        return WHOLE
    try:
        w = float(key)
    except (TypeError, ValueError):
        raise LimitsError(f"rms key {key!r} is neither 'whole' nor a window length in seconds") from None
    if not (math.isfinite(w) and w > 0.0):
        raise LimitsError(f"rms key {key!r}: a window length must be a positive finite number of seconds")
    return repr(w)


def _vector(x, label: str) -> np.ndarray:
    """x as a float64 array (its shape is checked by `Limits.validate`)."""
    try:
        return np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError, OverflowError):  # OverflowError: an integer beyond float64 (JSON 1e400 as digits)
        raise LimitsError(f"{label} must be a list of numbers, one per joint") from None


def _as_float_array(x, label: str):
    """Lists and numeric NumPy arrays become float64 arrays; JAX arrays and tracers pass through."""
    if isinstance(x, (list, tuple)) or (isinstance(x, np.ndarray) and x.dtype.kind in "iuf"):
        return _vector(x, label)
    return x


def _rms_dict(d, kind: str) -> dict:
    """RMS dict with canonical keys, ``"whole"`` first, then windows by length."""
    if not isinstance(d, Mapping):
        raise LimitsError(f"{kind} rms must map 'whole' or window lengths (s) to limits, got {type(d).__name__}")
    out = {}
    for key, value in d.items():
        k = rms_key(key)
        if k in out:
            raise LimitsError(f"{kind} rms has the window {k} s twice (keys {list(d)})")
        out[k] = _as_float_array(value, _rms_label(kind, k))
    return {k: out[k] for k in sorted(out, key=lambda k: -1.0 if k == WHOLE else float(k))}


def _rms_label(kind: str, key: str) -> str:
    return f"{kind} rms (whole trajectory)" if key == WHOLE else f"{kind} rms ({key} s window)"


def _joint(i: int, robot: Optional[Robot]) -> str:
    return f"joint {robot.joint_names[i]!r}" if robot is not None else f"joint {i}"


def _per_joint(x, n: int, label: str) -> np.ndarray:
    """Scalar or (n,) -> (n,) float64 array."""
    a = np.asarray(x, dtype=np.float64)
    if a.shape not in ((), (n,)):
        raise LimitsError(f"{label} must be a scalar or one value per joint ({n}), got shape {a.shape}")
    return np.broadcast_to(a, (n,)).copy()


def _numbers(x, label: str):
    """x unchanged, or LimitsError where a JSON value holds text or true/false (NumPy reads "1" and true as numbers)."""
    items = x if isinstance(x, (list, tuple)) else [x]
    if any(isinstance(v, (str, bool)) for v in items):
        raise LimitsError(f"{label} must be a list of numbers, one per joint (no text, no true/false); got {x!r:.60}")
    return x


def _expect_keys(obj, name: str, required: tuple, optional: tuple = ()) -> None:
    if not isinstance(obj, Mapping):
        raise LimitsError(f"{name} must be a JSON object, got {type(obj).__name__}")
    missing = [k for k in required if k not in obj]
    if missing:
        raise LimitsError(
            f"{name} is missing {', '.join(map(repr, missing))} (required: position lower/upper and "
            "velocity, acceleration and torque peaks; rms entries are optional)"
        )
    unknown = [k for k in obj if k not in required + optional]
    if unknown:
        allowed = ", ".join(required + optional)
        raise LimitsError(f"unknown key(s) {', '.join(map(repr, unknown))} in {name}; allowed: {allowed}")


def _tool_peak(x):
    """A tool-speed peak as given: a number, or one per segment with None (JSON null) for an unlimited
    segment (inf); anything else (arrays, tracers, the leaves JAX puts in a pytree) passes through and
    is checked by `ToolSpeed.validate`."""
    if isinstance(x, (list, tuple)):
        if any(isinstance(v, (str, bool)) for v in x):
            raise LimitsError(f"tool speed peak must be numbers (m/s) or null, got {x!r:.60}")
        return _vector([math.inf if v is None else v for v in x], "tool speed peak")
    if isinstance(x, (int, float)) and not isinstance(x, bool):
        return np.float64(x)
    return _as_float_array(x, "tool speed peak")


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True, eq=False)
class ToolSpeed:
    """A Cartesian speed limit ``|v(point)| <= peak`` for a point fixed on a frame of the robot.

    Attributes:
        peak: m/s, one number for the whole path or one per segment (inf, or null in JSON, for a
            segment without the limit: only the segments inside a shared zone are slowed).
        point: (3,) m, the point in the frame's axes (default its origin).
        frame: a frame name of the URDF; None: the tool frame (the URDF's last frame, ``tool0`` on
            the UR arms).

    The speed is that of the point in the base frame (collaborative speed and separation
    monitoring bounds it, e.g. 0.25 m/s near people). A JAX pytree (``peak`` and ``point`` are leaves).
    """

    peak: object
    point: object = (0.0, 0.0, 0.0)
    frame: Optional[str] = dataclasses.field(default=None, metadata=dict(static=True))

    def __post_init__(self):
        object.__setattr__(self, "peak", _tool_peak(self.peak))
        object.__setattr__(self, "point", _as_float_array(self.point, "tool speed point"))

    def frame_name(self, robot: Robot) -> str:
        return robot.tool_frame if self.frame is None else self.frame

    def validate(self, robot: Optional[Robot] = None) -> None:
        """Raise `LimitsError` unless the peak is > 0 (a number or one per segment), the point finite
        (3,), and (with ``robot``) the frame one of the robot's."""
        if isinstance(self.peak, (str, bool)) or self.peak is None:
            raise LimitsError(f"tool speed peak must be a number in m/s or one per segment, got {self.peak!r:.60}")
        peak = _vector(self.peak, "tool speed peak")
        if peak.ndim > 1 or peak.size == 0:
            raise LimitsError(f"tool speed peak must be a number or one per segment, got shape {peak.shape}")
        if np.any(np.isnan(peak)) or np.any(peak <= 0.0):
            raise LimitsError(f"tool speed peak must be > 0 m/s (null: no limit on a segment), got {peak.tolist()}")
        if np.all(np.isinf(peak)):
            raise LimitsError("tool speed peak is unlimited on every segment: drop the tool_speed entry instead")
        point = _vector(self.point, "tool speed point")
        if point.shape != (3,) or not np.all(np.isfinite(point)):
            raise LimitsError(f"tool speed point must be 3 finite numbers (m, in the frame), got {point.tolist()}")
        if self.frame is not None and not isinstance(self.frame, str):
            raise LimitsError(f"tool speed frame must be a frame name, got {self.frame!r}")
        if robot is not None:
            name = self.frame_name(robot)
            if name not in robot.frame_names:
                raise LimitsError(f"tool speed frame {name!r} is not a frame of robot {robot.name!r} "
                                  f"(frames: {', '.join(robot.frame_names)})")

    def check_segments(self, N: int) -> None:
        """Raise `LimitsError` unless the peak is one number or one per segment of a path of N segments."""
        peak = np.shape(self.peak)
        if peak not in ((), (N,)):
            raise LimitsError(f"tool speed peak has {peak[0]} values but the path has {N} segments "
                              "(give one number, or one per segment)")

    def segment_peaks(self, N: int, xp=np, dtype=np.float64):
        """The peak of every segment (N,), m/s (inf where unlimited)."""
        return xp.broadcast_to(xp.asarray(self.peak, dtype), (N,))

    def to_dict(self) -> dict:
        peak = np.asarray(self.peak, dtype=np.float64)
        out = {"peak": float(peak) if peak.ndim == 0 else [None if np.isinf(v) else float(v) for v in peak],
               "point": np.asarray(self.point, dtype=np.float64).tolist()}
        if self.frame is not None:
            out["frame"] = self.frame
        return out

    @classmethod
    def from_dict(cls, d: Mapping) -> "ToolSpeed":
        if isinstance(d, Mapping) and "peak" not in d:
            raise LimitsError("tool_speed needs a 'peak' (m/s: one number, or one per segment)")
        _expect_keys(d, "tool_speed", ("peak",), ("point", "frame"))
        point = d.get("point", [0.0, 0.0, 0.0])
        if isinstance(point, (str, bool)) or (isinstance(point, list) and any(isinstance(v, (str, bool)) for v in point)):
            raise LimitsError(f"tool speed point must be 3 numbers (m, in the frame), got {point!r:.60}")
        if isinstance(d["peak"], (str, bool)) or d["peak"] is None:
            raise LimitsError(f"tool speed peak must be a number in m/s or one per segment, got {d['peak']!r:.60}")
        t = cls(peak=d["peak"], point=point, frame=d.get("frame"))
        t.validate()
        return t


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True, eq=False)
class Limits:
    """Per-joint position, peak and continuous (RMS) limits of an n-joint robot.

    Every array is (n,) float64 (lists are accepted and converted). Peaks are symmetric,
    ``|x(t)| <= peak`` at every instant; an RMS limit bounds
    ``sqrt(integral x(t)^2 dt / length)`` over the whole motion or over every window of a
    given length, the robot resting outside the motion (docs/limits.md).

    Attributes:
        position_lower: (n,) lowest position, rad (m for a prismatic joint).
        position_upper: (n,) highest position, rad (m).
        velocity_peak: (n,) rad/s (m/s).
        acceleration_peak: (n,) rad/s^2 (m/s^2).
        torque_peak: (n,) N m (N).
        velocity_rms: dict from ``"whole"`` or a window length in s (canonical decimal
            string, e.g. ``"2.0"``) to an (n,) RMS limit in rad/s; may be empty.
        torque_rms: the same for torque, N m.
        tool_speed: an optional `ToolSpeed`, ``|v| <= peak`` (m/s) for a point on a frame.

    A JAX pytree: the arrays are leaves (``jax.grad`` with respect to limit values works),
    the RMS keys are structure.
    """

    position_lower: np.ndarray  # (n,) rad (m for prismatic)
    position_upper: np.ndarray  # (n,)
    velocity_peak: np.ndarray  # (n,) rad/s
    acceleration_peak: np.ndarray  # (n,) rad/s^2
    torque_peak: np.ndarray  # (n,) N m
    velocity_rms: dict  # {"whole": (n,), "2.0": (n,), ...}
    torque_rms: dict  # same
    tool_speed: Optional[ToolSpeed] = None  # Cartesian speed limit of a point on a frame

    def __post_init__(self):
        for f in ("position_lower", "position_upper", "velocity_peak", "acceleration_peak", "torque_peak"):
            object.__setattr__(self, f, _as_float_array(getattr(self, f), f.replace("_", " ")))
        for kind in _KINDS:
            object.__setattr__(self, f"{kind}_rms", _rms_dict(getattr(self, f"{kind}_rms"), kind))

    @property
    def n(self) -> int:
        """Number of joints."""
        return int(np.shape(self.position_lower)[0])

    def _rms(self, kind: str) -> dict:
        if kind not in _KINDS:
            raise ValueError(f"kind must be 'velocity' or 'torque', got {kind!r}")
        return getattr(self, f"{kind}_rms")

    def windows(self, kind: str) -> tuple:
        """Sorted window lengths (s) of the ``kind`` ('velocity' or 'torque') RMS limits."""
        return tuple(float(k) for k in self._rms(kind) if k != WHOLE)

    def scaled_peaks(self, factor) -> Limits:
        """Copy with velocity, acceleration and torque peaks times ``factor`` (scalar or (n,)); RMS unchanged.

        With ``factor < 1`` an RMS limit may exceed its new peak, which `validate` rejects.
        """
        return dataclasses.replace(
            self,
            velocity_peak=self.velocity_peak * factor,
            acceleration_peak=self.acceleration_peak * factor,
            torque_peak=self.torque_peak * factor,
        )

    def with_tool_speed(self, peak, point=(0.0, 0.0, 0.0), frame: Optional[str] = None) -> Limits:
        """Copy with the tool-speed limit ``|v(point)| <= peak`` (`ToolSpeed`: peak in m/s, one number
        or one per segment with None for no limit; point (3,) m in ``frame``, default the tool frame);
        ``peak=None`` drops it."""
        return dataclasses.replace(self, tool_speed=None if peak is None else ToolSpeed(peak, point, frame))

    def peak_only(self, keep_structure: bool = False) -> Limits:
        """The peak limits alone: a copy without RMS limits, or with ``keep_structure`` every RMS
        limit set to its peak.

        An RMS of |x| never exceeds the peak of |x|, so RMS limits at the peak cannot bind: the
        problem is the peak-only one, with the pytree structure of ``self``, so that it reuses the
        solver compiled for ``self`` instead of compiling a second problem (a minute on a 2-core CPU).
        """
        if not keep_structure:
            return dataclasses.replace(self, velocity_rms={}, torque_rms={})
        return dataclasses.replace(
            self,
            velocity_rms={k: np.asarray(self.velocity_peak, dtype=float) for k in self.velocity_rms},
            torque_rms={k: np.asarray(self.torque_peak, dtype=float) for k in self.torque_rms},
        )

    def _entries(self) -> list:
        """(label, array) of every limit: position, peaks, then RMS limits."""
        return [
            ("position lower", self.position_lower),
            ("position upper", self.position_upper),
            ("velocity peak", self.velocity_peak),
            ("acceleration peak", self.acceleration_peak),
            ("torque peak", self.torque_peak),
        ] + [(_rms_label(kind, k), a) for kind in _KINDS for k, a in self._rms(kind).items()]

    def validate(self, robot: Optional[Robot] = None) -> None:
        """Raise `LimitsError` naming the first problem; nothing is clipped.

        Checks: one value per joint everywhere (and ``robot.n`` joints if given), finite
        values, positive peaks and RMS limits, ``lower < upper``, RMS limits <= their peak, and the
        tool-speed limit (`ToolSpeed.validate`: its frame one of the robot's).
        """
        robot = None if robot is None else base_robot(robot)
        entries = [(label, _vector(a, label)) for label, a in self._entries()]
        for label, a in entries:
            if a.ndim != 1:
                raise LimitsError(f"{label} must be one value per joint, got shape {a.shape}")
        n = len(entries[0][1])
        if robot is not None and robot.n != n:
            raise LimitsError(f"limits are for {n} joints but robot {robot.name!r} has {robot.n}")
        for label, a in entries:
            if len(a) != n:
                raise LimitsError(f"{label} has {len(a)} values but position lower has {n}")
        for label, a in entries:
            bad = np.flatnonzero(~np.isfinite(a))
            if bad.size:
                raise LimitsError(f"{label} of {_joint(bad[0], robot)} is {a[bad[0]]}: limits must be finite")
        for label, a in entries[2:]:
            bad = np.flatnonzero(a <= 0.0)
            if bad.size:
                raise LimitsError(f"{label} of {_joint(bad[0], robot)} is {a[bad[0]]}: it must be > 0")
        if self.tool_speed is not None:
            if not isinstance(self.tool_speed, ToolSpeed):
                raise LimitsError(f"tool_speed must be a ToolSpeed, got {type(self.tool_speed).__name__}")
            self.tool_speed.validate(robot)
        lower, upper = entries[0][1], entries[1][1]
        bad = np.flatnonzero(lower >= upper)
        if bad.size:
            i = bad[0]
            raise LimitsError(f"position lower {lower[i]} is not below position upper {upper[i]} at {_joint(i, robot)}")
        for kind in _KINDS:
            peak = _vector(getattr(self, f"{kind}_peak"), kind)
            for k, a in self._rms(kind).items():
                a = _vector(a, k)
                bad = np.flatnonzero(a > peak)
                if bad.size:
                    i = bad[0]
                    raise LimitsError(
                        f"{_rms_label(kind, k)} {a[i]} exceeds the {kind} peak {peak[i]} at {_joint(i, robot)}"
                    )

    @classmethod
    def default(
        cls,
        robot: Robot,
        acceleration=DEFAULT_ACCELERATION,
        velocity_rms: Optional[Mapping] = None,
        torque_rms: Optional[Mapping] = None,
    ) -> Limits:
        """Limits from the robot's URDF plus typical continuous ratings.

        Position bounds, velocity peak and torque peak are the URDF's lower/upper,
        velocity and effort. ``acceleration``: peak in rad/s^2, scalar or (n,)
        (default 10). ``velocity_rms`` / ``torque_rms``: fractions of the peak per RMS
        key, each a scalar or (n,), e.g. ``{"whole": 0.6, "2.0": 0.8}``; None gives
        velocity whole 0.6 and 2 s window 0.85, torque whole 0.6 and 2 s window 0.8;
        ``{}`` gives no RMS limit. These are typical servo continuous/peak ratios,
        not data of any vendor.
        """
        n = robot.n
        v_peak = np.asarray(robot.velocity_limit, dtype=np.float64)
        t_peak = np.asarray(robot.effort_limit, dtype=np.float64)
        v_frac = DEFAULT_VELOCITY_RMS if velocity_rms is None else velocity_rms
        t_frac = DEFAULT_TORQUE_RMS if torque_rms is None else torque_rms
        limits = cls(
            position_lower=np.asarray(robot.position_lower, dtype=np.float64),
            position_upper=np.asarray(robot.position_upper, dtype=np.float64),
            velocity_peak=v_peak,
            acceleration_peak=_per_joint(acceleration, n, "acceleration"),
            torque_peak=t_peak,
            velocity_rms={k: _per_joint(f, n, f"velocity rms fraction {k!r}") * v_peak for k, f in v_frac.items()},
            torque_rms={k: _per_joint(f, n, f"torque rms fraction {k!r}") * t_peak for k, f in t_frac.items()},
        )
        try:
            limits.validate(robot)
        except LimitsError as e:
            raise LimitsError(f"default limits from the URDF of {robot.name!r}: {e}") from None
        return limits

    @classmethod
    def from_dict(cls, d: Mapping) -> Limits:
        """Limits from the JSON object of docs/limits.md (validated, without a robot)."""
        _expect_keys(d, "limits", ("position", "velocity", "acceleration", "torque"), ("tool_speed",))
        pos, vel, acc, tor = d["position"], d["velocity"], d["acceleration"], d["torque"]
        _expect_keys(pos, "position", ("lower", "upper"))
        _expect_keys(vel, "velocity", ("peak",), ("rms",))
        _expect_keys(acc, "acceleration", ("peak",))
        _expect_keys(tor, "torque", ("peak",), ("rms",))
        rms = {kind: d[kind].get("rms", {}) for kind in _KINDS}
        for kind, r in rms.items():
            if isinstance(r, Mapping):
                rms[kind] = {k: _numbers(v, f"{kind} rms {k!r}") for k, v in r.items()}
        limits = cls(
            position_lower=_numbers(pos["lower"], "position lower"),
            position_upper=_numbers(pos["upper"], "position upper"),
            velocity_peak=_numbers(vel["peak"], "velocity peak"),
            acceleration_peak=_numbers(acc["peak"], "acceleration peak"),
            torque_peak=_numbers(tor["peak"], "torque peak"),
            velocity_rms=rms["velocity"],
            torque_rms=rms["torque"],
            tool_speed=ToolSpeed.from_dict(d["tool_speed"]) if "tool_speed" in d else None,
        )
        limits.validate()
        return limits

    def to_dict(self) -> dict:
        """The JSON object of docs/limits.md (lists of floats; "rms" only where non-empty)."""

        def floats(a) -> list:
            return np.asarray(a, dtype=np.float64).tolist()

        out = {
            "position": {"lower": floats(self.position_lower), "upper": floats(self.position_upper)},
            "velocity": {"peak": floats(self.velocity_peak)},
            "acceleration": {"peak": floats(self.acceleration_peak)},
            "torque": {"peak": floats(self.torque_peak)},
        }
        for kind in _KINDS:
            if self._rms(kind):
                out[kind]["rms"] = {k: floats(a) for k, a in self._rms(kind).items()}
        if self.tool_speed is not None:
            out["tool_speed"] = self.tool_speed.to_dict()
        return out

    @classmethod
    def from_json(cls, path: PathLike) -> Limits:
        """Read and validate a limits JSON file; any problem is a `LimitsError` naming the file."""
        try:
            with open(path, encoding="utf-8") as f:
                d = json.load(f)
            return cls.from_dict(d)
        except OSError as e:
            raise LimitsError(f"limits file {os.fspath(path)}: cannot be read ({e.strerror or e})") from None
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise LimitsError(f"limits file {os.fspath(path)}: not valid JSON ({e})") from None
        except RecursionError:
            raise LimitsError(f"limits file {os.fspath(path)}: not valid limits JSON (nested too deeply)") from None
        except LimitsError as e:
            raise LimitsError(f"limits file {os.fspath(path)}: {e}") from None

    def to_json(self, path: PathLike) -> None:
        """Validate and write the JSON of `to_dict`, one quantity per line."""
        self.validate()
        body = ",\n".join(f"  {json.dumps(k)}: {json.dumps(v)}" for k, v in self.to_dict().items())
        with open(path, "w", encoding="utf-8") as f:
            f.write("{\n" + body + "\n}\n")


def check_rest_feasible(robot: Robot, limits: Limits, q, labels: Optional[Sequence[str]] = None) -> None:
    """Raise `LimitsError` if the robot cannot rest at the poses ``q`` (k, n) or (n,), rad; the message
    names pose i by ``labels[i]`` (default "pose i").

    Holding pose q needs the gravity torque |G(q)| (float64) within the torque peak and
    every torque RMS window limit (a window spent wholly at rest has RMS |G(q)|). The
    whole-trajectory RMS is not checked: it covers only [0, T], where the robot may
    move to poses that need less torque.
    """
    limits.validate(robot)
    q = np.atleast_2d(np.asarray(q, dtype=np.float64))
    if q.ndim != 2 or q.shape[1] != robot.n:
        raise LimitsError(f"rest poses must have shape (k, {robot.n}), got {q.shape}")
    bad = np.argwhere(~np.isfinite(q))
    if bad.size:
        raise LimitsError(f"rest pose {bad[0][0]} is not finite at {_joint(bad[0][1], robot)}: {q[tuple(bad[0])]}")
    g = np.abs(inverse_dynamics64(robot, q, 0.0, 0.0))
    bounds = [("torque peak", limits.torque_peak)] + [
        (_rms_label("torque", k), a) for k, a in limits.torque_rms.items() if k != WHOLE
    ]
    for label, bound in bounds:
        ratio = g / np.asarray(bound, dtype=np.float64)
        pose, j = np.unravel_index(np.argmax(ratio), ratio.shape)
        if ratio[pose, j] > 1.0:
            raise LimitsError(
                f"the robot cannot rest at {labels[pose] if labels else f'pose {pose}'}: gravity torque {g[pose, j]:.6g} N m at {_joint(j, robot)} "
                f"exceeds its {label} {float(bound[j]):.6g} N m"
            )


def check_positions(limits: Limits, W, robot: Optional[Robot] = None) -> None:
    """Raise `LimitsError` naming the first waypoint of ``W`` (N+1, n) or (B, N+1, n) outside [lower, upper]."""
    if robot is not None:
        limits.validate(robot)
    W = np.asarray(W, dtype=np.float64)
    n = limits.n
    if W.ndim not in (2, 3) or W.shape[-1] != n:
        raise LimitsError(f"waypoints must have shape (N+1, {n}) or (B, N+1, {n}), got {W.shape}")
    lower, upper = np.asarray(limits.position_lower), np.asarray(limits.position_upper)
    bad = np.argwhere(~((W >= lower) & (W <= upper)))  # NaN counts as outside
    if bad.size:
        *where, j = bad[0]
        at = f"waypoint {where[-1]}" if len(where) == 1 else f"path {where[0]}, waypoint {where[1]}"
        raise LimitsError(
            f"{at}: {_joint(j, robot)} position {W[tuple(bad[0])]} is outside its limits [{lower[j]}, {upper[j]}]"
        )
