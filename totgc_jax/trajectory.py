"""The executed trajectory: piecewise-constant acceleration (docs/trajectory.md).

On interval k = [t_k, t_{k+1}] the acceleration ``qdd[k]`` is constant, so q is
quadratic and qd linear inside it; before 0 and after T the robot rests at the
start and end pose. Everything here is plain NumPy float64, torques included
(the robot's Newton-Euler code run on NumPy arrays, ``robot.dynamics.inverse_dynamics64``).
"""
from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path
from typing import Optional, Union

import numpy as np

from .robot import Robot
from .robot import payload as _payload
from .robot.dynamics import inverse_dynamics64

_ARRAYS = ("t", "q", "qd", "qdd", "tau", "waypoint_index")
#: file formats of `Trajectory.save`: knots (npz), or samples at a rate plus the knots (csv, json)
FORMATS = ("npz", "csv", "json")
#: sampling rate of the csv and json exports when none is given, Hz
DEFAULT_RATE_HZ = 100.0
_KNOTS_KEY = "totgc_knots"  # json: the exact knots beside the ROS fields; csv: a '# knots:' comment line


@dataclasses.dataclass(frozen=True)
class Samples:
    """The motion at times t (...) s: q, qd (rad, rad/s), qdd (rad/s^2), tau (N m), each (..., n)."""

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    tau: np.ndarray


@dataclasses.dataclass(frozen=True, eq=False)
class Trajectory:
    """Knots of a motion with constant acceleration on each of its M intervals (docs/trajectory.md).

    Attributes:
        t: (M+1,) knot times in s, ``t[0] = 0``, ``t[M] = T``.
        q: (M+1, n) knot positions, rad (m for a prismatic joint).
        qd: (M+1, n) knot velocities, rad/s.
        qdd: (M, n) acceleration on interval k = [t[k], t[k+1]], rad/s^2.
        tau: (M, n) torque at the left end of interval k (with that interval's acceleration), N m.
        waypoint_index: (N+1,) int, the knot at which waypoint i is reached.
        joint_names: the robot's joint names, or ``()``.
        payload: ``()`` when the motion carries no payload, else one entry per segment, a
            `totgc_jax.Payload` or None: every torque of this trajectory (``tau``, `evaluate`,
            `sample`, `time_scaled`, the certifier) carries it, and the saved files record it.

    Before 0 and after T the robot rests at ``q[0]`` and ``q[M]``. Save and load with
    `save` / `load` (npz, csv, ROS JointTrajectory json; docs/files.md); sample the motion
    with `sample` or `evaluate`. Two trajectories compare equal when every array is equal.
    """

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    tau: np.ndarray
    waypoint_index: np.ndarray
    joint_names: tuple[str, ...] = ()
    payload: tuple = ()

    def __post_init__(self) -> None:
        for name in _ARRAYS:
            dtype = np.int64 if name == "waypoint_index" else np.float64
            object.__setattr__(self, name, np.array(getattr(self, name), dtype=dtype))
        object.__setattr__(self, "joint_names", tuple(str(s) for s in self.joint_names))
        M, n = self.qdd.shape
        shapes = dict(t=(M + 1,), q=(M + 1, n), qd=(M + 1, n), tau=(M, n))
        for name, shape in shapes.items():
            if getattr(self, name).shape != shape:
                raise ValueError(f"trajectory field {name!r} has shape {getattr(self, name).shape}, expected {shape}")
        if self.waypoint_index.ndim != 1:
            raise ValueError("waypoint_index must be one-dimensional")
        payload = tuple(self.payload or ())
        if payload and len(payload) != len(self.waypoint_index) - 1:
            raise ValueError(f"trajectory payload has {len(payload)} entries for {len(self.waypoint_index) - 1} segments")
        object.__setattr__(self, "payload", () if all(p is None for p in payload) else payload)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Trajectory):
            return NotImplemented
        return self.joint_names == other.joint_names and all(
            np.array_equal(getattr(self, k), getattr(other, k)) for k in _ARRAYS
        ) and _payload.payloads_to_list(self.payload) == _payload.payloads_to_list(other.payload)

    __hash__ = None  # arrays are mutable

    @classmethod
    def from_motion(cls, robot, q0, dt, qdd, waypoint_index, payload=None) -> "Trajectory":
        """Roll out the knots from rest at q0 (n,), interval lengths dt (M,) s and accelerations qdd (M, n).

        robot: a `Robot` (with ``payload``: one per segment, see `tg.plan`) or a robot that
        already carries its payloads (``robot.payload.LoadedRobot``)."""
        return cls.from_motions(robot, np.asarray(q0)[None], np.asarray(dt)[None], np.asarray(qdd)[None],
                                waypoint_index, payload)[0]

    @classmethod
    def from_motions(cls, robot, q0, dt, qdd, waypoint_index, payload=None) -> list:
        """`from_motion` of B motions on the same intervals and payloads: q0 (B, n), dt (B, M) s,
        qdd (B, M, n) -> B trajectories, the torques of all of them from one inverse-dynamics call."""
        q0 = np.asarray(q0, dtype=np.float64)
        dt = np.asarray(dt, dtype=np.float64)
        qdd = np.asarray(qdd, dtype=np.float64)
        if qdd.ndim != 3 or dt.shape != qdd.shape[:2] or q0.shape != (qdd.shape[0], qdd.shape[2]):
            raise ValueError(f"motions need q0 (B, n), dt (B, M) and qdd (B, M, n), got {q0.shape}, {dt.shape}, {qdd.shape}")
        B, M, n = qdd.shape
        zero = np.zeros((B, 1, n))
        step = dt[..., None]
        qd = np.concatenate([zero, np.cumsum(qdd * step, axis=1)], axis=1)
        q = q0[:, None] + np.concatenate([zero, np.cumsum(qd[:, :-1] * step + 0.5 * qdd * step**2, axis=1)], axis=1)
        t = np.concatenate([np.zeros((B, 1)), np.cumsum(dt, axis=1)], axis=1)
        loaded = _payload.load(robot, payload, len(waypoint_index) - 1)
        carried = loaded.payloads if isinstance(loaded, _payload.LoadedRobot) else ()
        base = _payload.base_robot(loaded)
        segments = np.tile(_payload.interval_segments(waypoint_index, M), B)
        flat = lambda a: a.reshape(B * M, n)
        tau = _payload.torques64(loaded, segments, flat(q[:, :-1]), flat(qd[:, :-1]), flat(qdd)).reshape(B, M, n)
        return [cls(t[b], q[b], qd[b], qdd[b], tau[b], waypoint_index, base.joint_names, carried) for b in range(B)]

    def dynamics(self, robot):
        """The robot that carries this trajectory's payloads (``robot`` itself without any)."""
        base = _payload.base_robot(robot)
        return _payload.load(base, self.payload or None, self.N)

    def torques(self, robot, k, q, qd, qdd) -> np.ndarray:
        """Float64 torque (..., n) of states q, qd, qdd (..., n) inside intervals k (...), each with
        its segment's payload."""
        k = np.broadcast_to(np.asarray(k), np.shape(q)[:-1])
        segments = _payload.interval_segments(self.waypoint_index, self.M)[k]
        loaded = self.dynamics(robot)
        if not isinstance(loaded, _payload.LoadedRobot):
            return inverse_dynamics64(loaded, q, qd, qdd)
        flat = lambda a: np.broadcast_to(np.asarray(a, dtype=np.float64), np.shape(q)).reshape(-1, self.n)
        return _payload.torques64(loaded, segments.ravel(), flat(q), flat(qd), flat(qdd)).reshape(np.shape(q))

    def rest_torques(self, robot) -> np.ndarray:
        """Gravity torque (2, n) holding the start pose (with segment 1's payload) and the end pose (segment N's)."""
        zero = np.zeros((2, self.n))
        return self.torques(robot, np.array([0, self.M - 1]), self.q[[0, -1]], zero, zero)

    @property
    def T(self) -> float:
        """Duration in s."""
        return float(self.t[-1])

    @property
    def M(self) -> int:
        """Number of intervals."""
        return self.qdd.shape[0]

    @property
    def N(self) -> int:
        """Number of segments (waypoints minus one)."""
        return len(self.waypoint_index) - 1

    @property
    def n(self) -> int:
        """Number of joints."""
        return self.q.shape[1]

    @property
    def dt(self) -> np.ndarray:
        """Interval lengths (M,) in s."""
        return np.diff(self.t)

    def local(self, k, s) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """q, qd, qdd at local time s (s after t_k) inside interval k, broadcast to (..., n).

        k: int array (...); s: array broadcastable to (..., n), e.g. (..., 1).
        """
        qdd = self.qdd[k]
        q = self.q[k] + self.qd[k] * s + 0.5 * qdd * s**2
        return q, self.qd[k] + qdd * s, np.broadcast_to(qdd, q.shape)

    def evaluate(self, robot: Robot, t) -> Samples:
        """The executed motion at times t (k,) s, resting outside [0, T].

        At a knot the interval on its right is used (its acceleration and torque);
        t = T uses the end of the last interval.
        """
        t = np.asarray(t, dtype=np.float64)
        tc = np.clip(t, 0.0, self.T)
        k = np.clip(np.searchsorted(self.t, tc, side="right") - 1, 0, self.M - 1)
        q, qd, qdd = self.local(k, (tc - self.t[k])[:, None])
        before, after = (t < 0.0)[:, None], (t > self.T)[:, None]
        rest = before | after
        q = np.where(before, self.q[0], np.where(after, self.q[-1], q))
        qd = np.where(rest, 0.0, qd)
        qdd = np.where(rest, 0.0, qdd)
        return Samples(t, q, qd, qdd, self.torques(robot, k, q, qd, qdd))

    def sample(self, robot: Robot, rate_hz: float) -> Samples:
        """The motion on the uniform grid t = 0, 1/rate_hz, 2/rate_hz, ..., with T as the last sample.

        Exact for the executed piecewise-quadratic motion (no interpolation): q, qd, qdd from
        each sample's own interval (`evaluate`; at a knot, the interval on its right),
        tau from the robot's float64 inverse dynamics at that state.
        """
        if not (np.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError(f"the sampling rate must be a positive number of Hz, got {rate_hz}")
        count = int(np.floor(self.T * rate_hz + 1e-9))
        t = np.arange(count + 1) / rate_hz
        if self.T - t[-1] > 1e-9 / rate_hz:
            t = np.append(t, self.T)
        t[-1] = self.T
        return self.evaluate(robot, t)

    def time_scaled(self, robot: Robot, factor: float) -> "Trajectory":
        """The same path executed ``factor`` times slower (factor > 1: slower), torques recomputed."""
        qd = self.qd / factor
        qdd = self.qdd / factor**2
        tau = self.torques(robot, np.arange(self.M), self.q[:-1], qd[:-1], qdd)
        return dataclasses.replace(self, t=self.t * factor, qd=qd, qdd=qdd, tau=tau)

    def joint_trajectory(self, robot: Robot, rate_hz: float = DEFAULT_RATE_HZ, knots: bool = True) -> dict:
        """The motion sampled at ``rate_hz`` as a ROS ``trajectory_msgs/JointTrajectory`` dict.

        Keys: ``header`` (zero stamp, empty frame), ``joint_names``, ``points``: one per sample
        of `sample`, each with ``positions``, ``velocities``, ``accelerations`` (rad,
        rad/s, rad/s^2), ``effort`` (N m) and ``time_from_start`` ``{sec, nanosec}``.
        With ``knots`` the exact knots ride along under the extra key ``"totgc_knots"`` so that
        `load` gives back this very trajectory; a strict ROS message converter wants it
        dropped (``d.pop("totgc_knots")``).
        """
        s = self.sample(robot, rate_hz)
        ns = np.round(s.t * 1e9).astype(np.int64)
        points = [
            {
                "positions": q.tolist(),
                "velocities": qd.tolist(),
                "accelerations": qdd.tolist(),
                "effort": tau.tolist(),
                "time_from_start": {"sec": int(k // 10**9), "nanosec": int(k % 10**9)},
            }
            for q, qd, qdd, tau, k in zip(s.q, s.qd, s.qdd, s.tau, ns)
        ]
        out = {
            "header": {"stamp": {"sec": 0, "nanosec": 0}, "frame_id": ""},
            "joint_names": list(self.joint_names or robot.joint_names),
            "points": points,
        }
        if knots:
            out[_KNOTS_KEY] = self._knots_dict()
        return out

    def _knots_dict(self) -> dict:
        out = {k: getattr(self, k).tolist() for k in _ARRAYS} | {"joint_names": list(self.joint_names)}
        if self.payload:
            out["payload"] = _payload.payloads_to_list(self.payload)
        return out

    @classmethod
    def _from_knots_dict(cls, d: dict, source: str) -> "Trajectory":
        missing = [k for k in _ARRAYS if k not in d]
        if missing:
            raise ValueError(f"{source}: the knots lack {', '.join(missing)}")
        arrays = {}
        for k in _ARRAYS:
            try:
                arrays[k] = np.array(d[k], dtype=np.int64 if k == "waypoint_index" else np.float64)
            except (TypeError, ValueError):
                raise ValueError(f"{source}: knot field {k!r} is not a numeric array") from None
        n = arrays["q"].shape[-1] if arrays["q"].ndim == 2 else 0
        if arrays["qdd"].size == 0 and n:  # (0, n) lists come back as (0,)
            arrays["qdd"] = arrays["qdd"].reshape(0, n)
            arrays["tau"] = arrays["tau"].reshape(0, n)
        payload = ()
        if d.get("payload"):
            payload = _payload.payloads_from_json_value(d["payload"], len(arrays["waypoint_index"]) - 1,
                                                        f"{source}: payload")
        return cls(**arrays, joint_names=tuple(d.get("joint_names", ())), payload=payload)

    def _csv_text(self, robot: Robot, rate_hz: float) -> str:
        s = self.sample(robot, rate_hz)
        names = list(self.joint_names or robot.joint_names)
        columns = ["t"] + [f"{kind}_{j}" for kind in ("q", "qd", "qdd", "tau") for j in names]
        head = [
            f"# totgc_jax trajectory sampled at {rate_hz:g} Hz: t [s], q [rad], qd [rad/s], qdd [rad/s^2], "
            f"tau [N m] per joint; T = {self.T!r} s",
            f"# knots: {json.dumps(self._knots_dict())}",
            "# columns: " + ",".join(columns),
        ]
        table = np.column_stack([s.t, s.q, s.qd, s.qdd, s.tau])
        rows = [",".join(f"{v:.12g}" for v in row) for row in table]
        return "\n".join(head + rows) + "\n"

    def save(
        self,
        path: Union[str, os.PathLike],
        format: Optional[str] = None,
        robot: Optional[Robot] = None,
        rate_hz: float = DEFAULT_RATE_HZ,
    ) -> None:
        """Write the trajectory to exactly ``path``.

        format: ``"npz"`` (the knot arrays plus ``joint_names``), ``"csv"`` or ``"json"``;
        default from the file's suffix (npz when it is none of them). csv and json hold the
        motion sampled at ``rate_hz`` (`sample`, so they need the ``robot`` for the
        torque) and the exact knots, in a ``# knots:`` comment line (csv) or under
        ``"totgc_knots"`` (json, else the ROS JointTrajectory layout of `joint_trajectory`).
        The csv rows are ``t, q[n], qd[n], qdd[n], tau[n]``; ``np.loadtxt(path, delimiter=",")``
        reads them (the header lines start with ``#``). `load` reads all three back to
        an equal Trajectory. Formats: docs/files.md.
        """
        fmt = format or format_from_path(path)
        if fmt not in FORMATS:
            raise ValueError(f"unknown trajectory format {fmt!r}: use one of {', '.join(FORMATS)}")
        if fmt == "npz":
            extra = {"payload": np.array(json.dumps(_payload.payloads_to_list(self.payload)))} if self.payload else {}
            with open(path, "wb") as f:
                np.savez(f, **{k: getattr(self, k) for k in _ARRAYS}, joint_names=np.array(self.joint_names, dtype=str),
                         **extra)
            return
        if robot is None:
            raise ValueError(f"saving a trajectory as {fmt} samples its torque: pass the robot")
        if not (np.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError(f"the sampling rate must be a positive number of Hz, got {rate_hz}")
        text = self._csv_text(robot, rate_hz) if fmt == "csv" else json.dumps(self.joint_trajectory(robot, rate_hz)) + "\n"
        with open(path, "w", encoding="utf-8") as f:
            f.write(text)

    @classmethod
    def load(cls, path: Union[str, os.PathLike]) -> "Trajectory":
        """Read a trajectory written by `save` (npz, csv or json, by the file's suffix)."""
        fmt = format_from_path(path)
        source = os.fspath(path)
        if fmt == "json":
            with open(path, encoding="utf-8") as f:
                try:
                    d = json.load(f)
                except json.JSONDecodeError as e:
                    raise ValueError(f"{source} is not valid JSON ({e})") from None
            if not isinstance(d, dict) or _KNOTS_KEY not in d:
                raise ValueError(f"{source} is not a totgc_jax trajectory: no {_KNOTS_KEY!r} entry")
            return cls._from_knots_dict(d[_KNOTS_KEY], source)
        if fmt == "csv":
            with open(path, encoding="utf-8") as f:
                for line in f:
                    if not line.startswith("#"):
                        break
                    if line.startswith("# knots:"):
                        try:
                            d = json.loads(line[len("# knots:"):])
                        except json.JSONDecodeError as e:
                            raise ValueError(f"{source}: unreadable knots line ({e})") from None
                        return cls._from_knots_dict(d, source)
            raise ValueError(f"{source} is not a totgc_jax trajectory: no '# knots:' line")
        with np.load(path, allow_pickle=False) as data:
            missing = [k for k in _ARRAYS if k not in data]
            if missing:
                raise ValueError(f"{source} is not a trajectory file: missing {', '.join(missing)}")
            names = tuple(data["joint_names"].tolist()) if "joint_names" in data else ()
            payload = ()
            if "payload" in data:
                try:
                    value = json.loads(str(data["payload"]))
                except json.JSONDecodeError as e:
                    raise ValueError(f"{source}: unreadable payload entry ({e})") from None
                payload = _payload.payloads_from_json_value(value, len(data["waypoint_index"]) - 1, f"{source}: payload")
            return cls(**{k: data[k] for k in _ARRAYS}, joint_names=names, payload=payload)


def format_from_path(path: Union[str, os.PathLike]) -> str:
    """``"csv"`` or ``"json"`` for those suffixes (any case), else ``"npz"``."""
    suffix = Path(path).suffix.lower().lstrip(".")
    return suffix if suffix in ("csv", "json") else "npz"
