"""Figures (matplotlib): trajectory profiles like the TOTG-C paper's Fig. 7, batch summaries.

Profiles are drawn from the executed motion at 17 points per interval (the acceleration jumps
at knots show as steps in torque), with the robot resting before 0 and after T. The RMS
panels show the sliding-window RMS over the window that *ends* at each time (exact
breakpoints of the certifier's integral, `window_rms_curve`), so
the time axis runs on to T + w, where the last window drains; the whole-trajectory RMS is
drawn as a dashed level over [0, T]. Limits are black: peaks dashed, whole-trajectory RMS
dash-dotted, window RMS dotted.

The functions return a ``matplotlib.figure.Figure`` (no pyplot state, safe off the main
thread) and write it to ``path`` when one is given.
"""
from __future__ import annotations

from typing import Optional, Sequence

import numpy as np

from .certify import window_rms_curve
from .limits import WHOLE, Limits
from .report import PlannerFigures, interval_samples
from .robot import Robot
from .trajectory import Trajectory

_UNITS = {"position": "rad", "velocity": "rad/s", "torque": "N m"}
_PEAK = dict(color="k", ls="--", lw=0.9)
_WHOLE = dict(color="k", ls="-.", lw=0.9)
_WINDOW = dict(color="k", ls=":", lw=1.2)


def _figure(rows: int, width: float = 9.0, height: float = 2.1):
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height * rows + 0.6), layout="constrained")
    axes = fig.subplots(rows, 1, sharex=True, squeeze=False)[:, 0]
    return fig, axes


def _profile(robot: Robot, traj: Trajectory, t_end: float):
    """Times (k,) and q, qd, tau (k, n) of the executed motion on [0, t_end] (rest after T)."""
    s = interval_samples(robot, traj)
    n = traj.n
    t = s.t.reshape(-1)
    q, qd, tau = (x.reshape(-1, n) for x in (s.q, s.qd, s.tau))
    if t_end > traj.T:
        rest = traj.evaluate(robot, np.array([traj.T + 1e-12, t_end]))
        t = np.concatenate([t, rest.t])
        q, qd, tau = (np.concatenate([a, b]) for a, b in ((q, rest.q), (qd, rest.qd), (tau, rest.tau)))
    return t, q, qd, tau


def _rms_panels(limits: Limits) -> list:
    """[(kind, window w)] of the RMS panels: one per kind with a window limit (the shortest)."""
    out = []
    for kind in ("velocity", "torque"):
        windows = limits.windows(kind)
        if windows or WHOLE in getattr(limits, f"{kind}_rms"):
            out.append((kind, windows[0] if windows else None))
    return out


def _limit_lines(ax, limits: Limits, kind: str, joint: int, rms: bool, window: Optional[float]) -> list:
    """Draw the limits of one panel; return (handle, label) pairs for the legend."""
    handles = []
    if not rms:
        peak = float(np.asarray(getattr(limits, f"{kind}_peak"))[joint])
        h = ax.axhline(peak, **_PEAK)
        ax.axhline(-peak, **_PEAK)
        handles.append((h, f"peak limit +-{peak:.3g} {_UNITS[kind]}"))
        return handles
    table = getattr(limits, f"{kind}_rms")
    if WHOLE in table:
        v = float(np.asarray(table[WHOLE])[joint])
        handles.append((ax.axhline(v, **_WHOLE), f"whole-trajectory RMS limit {v:.3g} {_UNITS[kind]}"))
    if window is not None:
        v = float(np.asarray(table[repr(float(window))])[joint])
        handles.append((ax.axhline(v, **_WINDOW), f"{window:g} s window RMS limit {v:.3g} {_UNITS[kind]}"))
    return handles


def _whole_rms(robot: Robot, traj: Trajectory, kind: str) -> np.ndarray:
    s = interval_samples(robot, traj)
    x = s.qd if kind == "velocity" else s.tau
    S = x.shape[1] - 1
    h = (traj.dt / S)[:, None, None]
    f = x**2
    integral = np.sum(h / 3.0 * (f[:, :-1:2] + 4.0 * f[:, 1::2] + f[:, 2::2]), axis=(0, 1))
    return np.sqrt(integral / traj.T)


def _draw(axes, robot, limits, items, joint, highlight_others: bool):
    """items: [(label, trajectory, W, color)]; draws every panel."""
    panels = _rms_panels(limits)
    w_max = max([w for _, w in panels if w is not None], default=0.0)
    t_end = max(traj.T for _, traj, _, _ in items) + w_max
    legend = {}
    for label, traj, W, color in items:
        t, q, qd, tau = _profile(robot, traj, t_end)
        data = {"position": q, "velocity": qd, "torque": tau}
        row = 0
        for kind in ("position", "velocity", "torque"):
            ax = axes[row]
            if highlight_others:
                others = [k for k in range(traj.n) if k != joint]
                ax.plot(t, data[kind][:, others], color="0.75", lw=0.7)
            (h,) = ax.plot(t, data[kind][:, joint], color=color, lw=1.4)
            legend.setdefault(label, h)
            row += 1
            for rkind, w in panels:
                if rkind != kind:
                    continue
                ax = axes[row]
                if w is not None:
                    ends, rms = window_rms_curve(traj, robot, kind, w, W)
                    if highlight_others:
                        ax.plot(ends, np.delete(rms, joint, axis=1), color="0.75", lw=0.7)
                    ax.plot(ends, rms[:, joint], color=color, lw=1.4)
                if WHOLE in getattr(limits, f"{kind}_rms"):
                    ax.plot([0.0, traj.T], [_whole_rms(robot, traj, kind)[joint]] * 2, color=color, lw=1.2, ls="--")
                row += 1
    from matplotlib.lines import Line2D

    level = Line2D([], [], color="0.4", lw=1.2, ls="--")
    row = 0
    for kind in ("position", "velocity", "torque"):
        ax = axes[row]
        ax.set_ylabel(f"{kind}\n[{_UNITS[kind]}]")
        if kind != "position":
            lines = _limit_lines(ax, limits, kind, joint, False, None)
            ax.legend([h for h, _ in lines], [lab for _, lab in lines], loc="best", fontsize=7)
        row += 1
        for rkind, w in panels:
            if rkind != kind:
                continue
            ax = axes[row]
            what = f"{w:g} s window RMS" if w is not None else "RMS"
            ax.set_ylabel(f"{kind} {what}\n[{_UNITS[kind]}]")
            lines = _limit_lines(ax, limits, kind, joint, True, w)
            if WHOLE in getattr(limits, f"{kind}_rms"):
                lines.append((level, "RMS over the whole motion [0, T] (same colour)"))
            ax.legend([h for h, _ in lines], [lab for _, lab in lines], loc="best", fontsize=7)
            ax.set_ylim(bottom=0.0)
            row += 1
    for ax in axes:
        ax.grid(True, lw=0.3, alpha=0.6)
        ax.set_xlim(0.0, t_end)
    axes[-1].set_xlabel("time [s]  (window RMS: over the window that ends at that time)")
    return legend


def comparison_figure(robot: Robot, limits: Limits, rows: Sequence[PlannerFigures], joint: int,
                      path=None, title: Optional[str] = None):
    """Paper Fig. 7 for several planners: position, velocity, torque of ``joint`` and their RMS curves."""
    panels = _rms_panels(limits)
    fig, axes = _figure(3 + len(panels))
    colors = ["C0", "C1", "C2", "C3", "C4", "C5"]
    items = [(r.name, r.trajectory, r.waypoints, colors[i % len(colors)]) for i, r in enumerate(rows)]
    legend = _draw(axes, robot, limits, items, joint, highlight_others=False)
    axes[0].legend(list(legend.values()), [f"{k} (T = {r.T:.2f} s)" for k, r in zip(legend, rows)],
                   loc="best", fontsize=8, ncol=2)
    fig.suptitle(title or f"{robot.name}: joint {robot.joint_names[joint]}", fontsize=11)
    if path is not None:
        fig.savefig(path, dpi=110)
    return fig


def worst_joint(certificate) -> int:
    """The joint of the certificate's largest ratio."""
    ratios = np.max(np.stack(list(certificate.ratios.values())), axis=0)
    return int(np.argmax(ratios))


def trajectory_figure(robot: Robot, limits: Limits, W, trajectory: Trajectory, certificate=None,
                      path=None, title: Optional[str] = None):
    """The Fig. 7 panels for one trajectory: the worst joint in colour with its limits, the others grey."""
    from .certify import certify

    W = np.asarray(W, dtype=float)
    cert = certificate if certificate is not None else certify(robot, limits, W, trajectory)
    joint = worst_joint(cert)
    panels = _rms_panels(limits)
    fig, axes = _figure(3 + len(panels))
    _draw(axes, robot, limits, [("", trajectory, W, "C3")], joint, highlight_others=True)
    from matplotlib.lines import Line2D

    handles = [Line2D([], [], color="C3", lw=1.4), Line2D([], [], color="0.75", lw=0.7)]
    axes[0].legend(handles, [f"{robot.joint_names[joint]} (worst joint; limits drawn are its own)", "other joints"],
                   loc="best", fontsize=8)
    status = "certified" if cert.certified else cert.status
    fig.suptitle(title or f"{robot.name}: T = {trajectory.T:.3f} s, {status}; worst {cert.worst} at "
                 f"{cert.worst_ratio:.3f} x its limit", fontsize=10)
    if path is not None:
        fig.savefig(path, dpi=110)
    return fig


def _hist_range(values):
    """A histogram's range: the values' own, widened to 0.1% of their size where they (nearly) coincide."""
    lo, hi = float(np.min(values)), float(np.max(values))
    pad = max(0.0, 1e-3 * max(abs(lo), abs(hi), 1e-12) - (hi - lo)) / 2
    return lo - pad, hi + pad


def batch_figure(result, path=None, title: Optional[str] = None):
    """Histograms of T (certified paths) and of each path's worst constraint ratio (a PlanResult)."""
    from matplotlib.figure import Figure

    from .certify import TOLERANCE

    fig = Figure(figsize=(9.0, 3.4), layout="constrained")
    ax_t, ax_r = fig.subplots(1, 2)
    T = np.array([p.T for p in result.paths if p.certified])
    ratios = np.array([p.certificate.worst_ratio for p in result.paths if p.certificate is not None])
    bins = max(5, min(30, int(np.sqrt(max(len(result), 1))) * 2))
    if len(T):
        ax_t.hist(T, bins=bins, range=_hist_range(T), color="C0", edgecolor="white", linewidth=0.5)
    ax_t.set_xlabel("trajectory time T [s] (certified paths)")
    ax_t.set_ylabel("paths")
    if len(ratios):
        ax_r.hist(ratios, bins=bins, range=_hist_range(ratios), color="C1", edgecolor="white", linewidth=0.5)
    ax_r.axvline(1.0, **_PEAK, label="limit")
    ax_r.axvline(TOLERANCE, color="C3", lw=0.9, label=f"certification tolerance {TOLERANCE}")
    ax_r.set_xlabel("worst constraint ratio (value / limit, any constraint)")
    ax_r.set_ylabel("paths")
    ax_r.legend(fontsize=8, loc="best", framealpha=0.9)
    for ax in (ax_t, ax_r):
        ax.grid(True, lw=0.3, alpha=0.6)
    ok = sum(p.certified for p in result.paths)
    fig.suptitle(title or f"{len(result)} paths, {ok} certified", fontsize=11)
    if path is not None:
        fig.savefig(path, dpi=110)
    return fig
