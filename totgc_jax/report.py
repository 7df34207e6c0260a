"""Paper-style comparison tables (TOTG-C paper, Tables I and II): limits, energy, actuator life.

Every figure is computed on the executed motion, like `certify` does: the
trajectory at 17 points per interval (torque by float64 inverse dynamics with the interval's
own acceleration), integrals by Simpson's rule per interval.

- Energy ``E = integral |tau . qd| dt`` (J) for the robot, ``integral |tau_j qd_j| dt`` per
  joint; average power ``E / T`` (W). Mechanical power at the joints: no motor or gear losses.
- Actuator life, paper eq. (19) (Harmonic Drive's wave-generator bearing life rule, which the
  paper cites as [26]): ``L_h = L_n (V_r / V_avg) (tau_r / tau_avg)^3`` with the average input
  speed ``V_avg = g integral |V| dt / T`` (V = qd in rpm, g the gear ratio) and the speed-weighted
  cubic mean torque ``tau_avg = (integral |V| |tau|^3 dt / integral |V| dt)^(1/3)``: the hours the
  gear lasts when the trajectory is repeated back to back.

The rating values (:data:`DEFAULT_RATING`) are illustrative, not the data of any robot: the
rated life L_n = 50,000 h and rated input speed 2,000 rpm are those of Harmonic Drive's CSG
series (L50 life of the wave-generator bearing, Harmonic Drive CSF/CSG catalogue, "Life of the
wave generator"); the gear ratio 100 is the usual ratio of strain-wave gears in arm joints; the
rated torque is 40% of each joint's torque peak, about the ratio of rated torque (at 2,000 rpm)
to the limit for repeated peak torque in such a rating table. Absolute hours depend on them;
ratios between planners depend only on the motion (for tau_r and V_r cancel).
"""
from __future__ import annotations

import dataclasses
from typing import Optional, Sequence

import numpy as np

from .certify import TOLERANCE, Certificate, certify
from .limits import WHOLE, Limits
from .robot import Robot
from .trajectory import Samples, Trajectory

#: samples per interval minus one (as the certifier's default)
SUBSTEPS = 16
RPM_PER_RAD_S = 60.0 / (2.0 * np.pi)


@dataclasses.dataclass(frozen=True)
class ActuatorRating:
    """Rated values for the life estimate of paper eq. (19).

    rated_life_h: L_n (h); rated_input_speed_rpm: V_r (motor side, rpm); gear_ratio: g;
    rated_torque_fraction: tau_r as a fraction of each joint's torque peak (or
    rated_torque: explicit (n,) N m, which takes precedence).
    """

    rated_life_h: float = 50_000.0
    rated_input_speed_rpm: float = 2_000.0
    gear_ratio: float = 100.0
    rated_torque_fraction: float = 0.4
    rated_torque: Optional[tuple] = None

    def torque(self, limits: Limits) -> np.ndarray:
        """Rated output torque per joint, N m."""
        if self.rated_torque is not None:
            return np.asarray(self.rated_torque, dtype=float)
        return self.rated_torque_fraction * np.asarray(limits.torque_peak, dtype=float)

    def describe(self, limits: Limits) -> str:
        tau = ", ".join(f"{v:g}" for v in self.torque(limits))
        return (f"L_n = {self.rated_life_h:g} h, V_r = {self.rated_input_speed_rpm:g} rpm, gear ratio "
                f"{self.gear_ratio:g}, tau_r = [{tau}] N m (illustrative, see totgc_jax/report.py)")


DEFAULT_RATING = ActuatorRating()


def interval_samples(robot: Robot, trajectory: Trajectory, substeps: int = SUBSTEPS) -> Samples:
    """The motion at substeps+1 equally spaced points of every interval: arrays (M, substeps+1, n)."""
    frac = np.arange(substeps + 1) / substeps
    s = trajectory.dt[:, None, None] * frac[None, :, None]
    k = np.arange(trajectory.M)[:, None]
    q, qd, qdd = trajectory.local(k, s)
    return Samples(trajectory.t[:-1, None] + s[..., 0], q, qd, qdd, trajectory.torques(robot, k, q, qd, qdd))


def _simpson(trajectory: Trajectory, f: np.ndarray) -> np.ndarray:
    """Integral over [0, T] of f sampled as (M, S+1, ...) on every interval (S even)."""
    S = f.shape[1] - 1
    h = (trajectory.dt / S).reshape((-1,) + (1,) * (f.ndim - 2))
    panels = f[:, :-1:2] + 4.0 * f[:, 1::2] + f[:, 2::2]
    return np.sum(h / 3.0 * panels.sum(axis=1), axis=0)


def energy(robot: Robot, trajectory: Trajectory, samples: Optional[Samples] = None) -> tuple[np.ndarray, float]:
    """(per-joint integral |tau_j qd_j| dt (n,), robot integral |tau . qd| dt), J."""
    s = samples if samples is not None else interval_samples(robot, trajectory)
    power = s.tau * s.qd
    return _simpson(trajectory, np.abs(power)), float(_simpson(trajectory, np.abs(power.sum(axis=-1))))


def actuator_life(
    robot: Robot, limits: Limits, trajectory: Trajectory, rating: ActuatorRating = DEFAULT_RATING,
    samples: Optional[Samples] = None,
) -> np.ndarray:
    """Estimated life (h) per joint, paper eq. (19); inf for a joint that does not move."""
    s = samples if samples is not None else interval_samples(robot, trajectory)
    V = np.abs(s.qd) * RPM_PER_RAD_S  # output speed, rpm
    moved = _simpson(trajectory, V)  # integral |V| dt
    with np.errstate(divide="ignore", invalid="ignore"):
        v_avg = rating.gear_ratio * moved / trajectory.T
        tau_avg = np.cbrt(_simpson(trajectory, V * np.abs(s.tau) ** 3) / moved)
        life = rating.rated_life_h * (rating.rated_input_speed_rpm / v_avg) * (rating.torque(limits) / tau_avg) ** 3
    return np.where(moved > 0, life, np.inf)


@dataclasses.dataclass(frozen=True)
class PlannerFigures:
    """What the tables show for one planner's trajectory (arrays per joint, (n,)).

    certificate: certify against the full limits; velocity / acceleration / torque: (min, max)
    pairs (2, n); rms: value per RMS constraint key (as in the certificate, e.g.
    "torque rms whole"); energy_joint (J), energy_robot (J); life (h).
    """

    name: str
    T: float
    trajectory: Trajectory
    waypoints: np.ndarray
    certificate: Certificate
    velocity: np.ndarray
    acceleration: np.ndarray
    torque: np.ndarray
    rms: dict
    energy_joint: np.ndarray
    energy_robot: float
    life: np.ndarray

    @property
    def meets_all_limits(self) -> bool:
        """Every peak and RMS ratio, every joint, within certify's 0.1% (waypoint checks aside)."""
        return all(float(np.max(r)) <= TOLERANCE for r in self.certificate.ratios.values())

    def worst(self) -> tuple[str, int, float]:
        """(constraint, joint, ratio) with the largest ratio."""
        key = max(self.certificate.ratios, key=lambda k: float(np.max(self.certificate.ratios[k])))
        j = int(np.argmax(self.certificate.ratios[key]))
        return key, j, float(self.certificate.ratios[key][j])


def evaluate(
    robot: Robot, limits: Limits, name: str, trajectory: Trajectory, W, rating: ActuatorRating = DEFAULT_RATING,
    certificate: Optional[Certificate] = None,
) -> PlannerFigures:
    """The table figures of one trajectory through waypoints W (N+1, n), against ``limits``."""
    W = np.asarray(W, dtype=float)
    cert = certificate if certificate is not None else certify(robot, limits, W, trajectory)
    s = interval_samples(robot, trajectory)
    n = trajectory.n

    def span(x):
        x = x.reshape(-1, n)
        return np.stack([x.min(axis=0), x.max(axis=0)])

    rms = {}
    for kind in ("velocity", "torque"):
        for key, bound in getattr(limits, f"{kind}_rms").items():
            label = f"{kind} rms {'whole' if key == WHOLE else key + 's'}"
            rms[label] = cert.ratios[label] * np.asarray(bound, dtype=float)
    e_joint, e_robot = energy(robot, trajectory, s)
    return PlannerFigures(
        name=name, T=trajectory.T, trajectory=trajectory, waypoints=W, certificate=cert,
        velocity=span(s.qd), acceleration=span(trajectory.qdd), torque=span(s.tau), rms=rms,
        energy_joint=e_joint, energy_robot=e_robot, life=actuator_life(robot, limits, trajectory, rating, s),
    )


def most_loaded_joint(rows: Sequence[PlannerFigures]) -> int:
    """The joint with the highest torque RMS ratio (whole or any window) over all rows.

    Falls back to the highest ratio of any kind when the limits have no torque RMS limit.
    (The paper shows "the joint with the largest motion", joint 2 of its arm; here the
    joint whose continuous torque rating is most used, the one TOTG-C exists for.)
    """
    keys = [k for k in rows[0].certificate.ratios if k.startswith("torque rms")] or list(rows[0].certificate.ratios)
    ratios = np.max([[r.certificate.ratios[k] for k in keys] for r in rows], axis=(0, 1))
    return int(np.argmax(ratios))


def _fmt(x: float) -> str:
    return f"{x:.4g}" if abs(x) < 1e4 else f"{x:.3g}"


def tables(rows: Sequence[PlannerFigures], limits: Limits, robot: Robot, joint: Optional[int] = None,
           rating: ActuatorRating = DEFAULT_RATING) -> str:
    """Tables I (limits of the most loaded joint) and II (power, energy, life) as text."""
    j = most_loaded_joint(rows) if joint is None else joint
    name = robot.joint_names[j]
    mark = lambda ratio: " !" if ratio > TOLERANCE else "  "  # noqa: E731

    def pair(a, ratios):
        return f"({_fmt(a[0, j])}, {_fmt(a[1, j])})" + mark(ratios[j])

    head = ["", "limit"] + [r.name for r in rows]
    body = [["trajectory time [s]", ""] + [f"{r.T:.3f}  " for r in rows]]
    units = {"velocity": "rad/s", "acceleration": "rad/s^2", "torque": "N m"}
    for kind, peak in (("velocity", limits.velocity_peak), ("acceleration", limits.acceleration_peak),
                       ("torque", limits.torque_peak)):
        body.append([f"{kind} (min, max) [{units[kind]}]", f"+-{_fmt(float(peak[j]))}"]
                    + [pair(getattr(r, kind), r.certificate.ratios[kind]) for r in rows])
        if kind == "acceleration":
            continue
        for key, bound in getattr(limits, f"{kind}_rms").items():
            label = f"{kind} rms {'whole' if key == WHOLE else key + 's'}"
            body.append([f"{kind} RMS {'whole' if key == WHOLE else f'{float(key):g} s'} [{units[kind]}]",
                         _fmt(float(bound[j]))]
                        + [_fmt(float(r.rms[label][j])) + mark(r.certificate.ratios[label][j]) for r in rows])
    body.append(["worst ratio, any limit and joint", "1"]
                + [f"{r.worst()[2]:.3f}" + mark(r.worst()[2]) for r in rows])
    worst = []
    for r in rows:
        key, jj, ratio = r.worst()
        if ratio > TOLERANCE:
            worst.append(f"{r.name}: {key.replace(' rms ', ' RMS ')} of {robot.joint_names[jj]} at {ratio:.3f} x its limit")

    def render(head, body):
        widths = [max(len(str(row[c])) for row in [head] + body) for c in range(len(head))]
        fmt_row = lambda row: "  ".join(  # noqa: E731
            str(x).ljust(w) if c == 0 else str(x).rjust(w) for c, (x, w) in enumerate(zip(row, widths)))
        return "\n".join([fmt_row(head), "  ".join("-" * w for w in widths)] + [fmt_row(row) for row in body])

    t1 = render(head, body) + "".join(f"\n  ! {w}" for w in worst)
    head2 = [""] + [r.name for r in rows]
    body2 = [
        [f"average power, {name} [W]"] + [f"{r.energy_joint[j] / r.T:.1f}" for r in rows],
        ["average power, robot [W]"] + [f"{r.energy_robot / r.T:.1f}" for r in rows],
        [f"energy, {name} [J]"] + [f"{r.energy_joint[j]:.1f}" for r in rows],
        ["energy, robot [J]"] + [f"{r.energy_robot:.1f}" for r in rows],
        [f"actuator life, {name} [h]"] + [f"{r.life[j]:.3g}" for r in rows],
    ]
    t2 = render(head2, body2)
    return (f"Table I: joint {name} (highest torque RMS ratio); ! = over its limit (by more than 0.1%)\n{t1}\n\n"
            f"Table II: energy = integral |tau . qd| dt, power = energy / T, life = paper eq. (19) with\n"
            f"{rating.describe(limits)}\n{t2}")


def payload_table(robot: Robot, limits: Limits, W, payload, trajectories) -> str:
    """Table III: trajectories (name, Trajectory) executed carrying ``payload`` (one per segment):
    T and the worst torque peak and RMS ratios under that payload, and whether each certifies."""
    from .robot.payload import payloads_to_list

    carried = "; ".join(f"{p['mass']:g} kg on segment{'s' if len(p['segments']) > 1 else ''} "
                        f"{', '.join(map(str, p['segments']))}" for p in payloads_to_list(payload))
    keys = ["torque"] + [f"torque rms {'whole' if k == WHOLE else k + 's'}" for k in limits.torque_rms]
    head = ["executed carrying the payload", "T [s]"] + [f"{k} ratio" for k in keys] + ["worst, any limit", "certified"]
    body = []
    for name, traj in trajectories:
        cert = certify(robot, limits, W, traj, payload=payload)
        body.append([name, f"{traj.T:.3f}"] + [f"{float(np.max(cert.ratios[k])):.3f}" for k in keys]
                    + [f"{cert.worst_ratio:.3f} ({cert.worst})", "yes" if cert.certified else "no"])
    widths = [max(len(r[i]) for r in [head] + body) for i in range(len(head))]
    line = lambda r: "  ".join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths)))
    return "\n".join([f"Table III: the path carrying a payload ({carried}); ratios under that payload",
                      line(head), "  ".join("-" * w for w in widths)] + [line(r) for r in body])
