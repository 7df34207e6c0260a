"""Reliability campaign: many seeded paths, every result certified or failed with a named status and reason.

    python benchmarks/reliability.py run        # every group not yet done, then the CLI checks and the report
    python benchmarks/reliability.py run --force --groups ur5_6x4 panda_2x6
    python benchmarks/reliability.py cli        # the command-line checks alone
    python benchmarks/reliability.py report     # merge benchmarks/results/raw/reliability/*.json
    python benchmarks/reliability.py list       # the groups, their shapes and path counts

Paths are grouped by problem shape (robot x waypoints x intervals per segment x batch size x RMS
keys), so that each group compiles the solver once; every batch of a group has the group's size.
Each group runs in its own subprocess (``group NAME``), under a time limit, and writes
benchmarks/results/raw/reliability/NAME.json; an exception inside a batch is caught and recorded
with its traceback, a crash or a time-out of the subprocess counts every path of the group as
failed. ``report`` checks every output (no NaN in T of a certified path, in a trajectory or in a
certificate; a reason for every failure; the expected status for the sets no trajectory can meet)
and writes benchmarks/results/reliability.{md,json}.

Limit sets (peaks from the URDF unless said; RMS keys "whole" and "2.0" s for velocity and torque):
  default: ``Limits.default(robot)``.
  A, B: as in benchmarks/planner_vs_ipopt.py (A has the values of default; B: torque RMS 15% / 20%).
  loose: acceleration 30 rad/s^2, every RMS limit at 95% (whole) / 99% (2 s) of its peak.
  tight: velocity peaks x 0.3, acceleration 2 rad/s^2; velocity RMS 50% / 70%, torque RMS 25% / 35%
      of the peaks. B and tight draw waypoints whose gravity torque is at most 80% of the whole-RMS
      limit (as set B of planner_vs_ipopt.py), so that the robot can rest at every waypoint.
  rms_eq_peak: default with every RMS limit equal to its peak.
  infeasible_peak: every path starts at a pose whose gravity torque on one joint is twice that
      joint's torque peak (the robot cannot rest there); expected status "infeasible".
  infeasible_rms: every path ends at a pose whose gravity torque on one joint is twice that joint's
      2 s torque RMS limit; expected "infeasible".
  outside: default limits, one waypoint 1e-9 rad beyond a position limit; expected "infeasible".
  low_whole_rms: default with one joint's whole torque RMS limit a tenth of its gravity torque at
      every waypoint: no proof of infeasibility exists (the whole RMS covers only the motion), so
      any status is accepted but a certified result is re-certified.
Hostile batches: stops (repeated waypoints, and a path whose waypoints are all the same),
near-duplicates (consecutive waypoints 1e-7 rad apart), waypoints exactly on a position limit,
float32 waypoints and limits, a float32 solve, a 30-waypoint path, RMS windows of 60 s (longer than
the whole motion), and float32 waypoints on a position limit with float64 limits (float32 rounds each
of ur5's limits outwards, so these must end "infeasible", naming the waypoint).
"""
from __future__ import annotations

import argparse
import collections
import dataclasses
import datetime
import json
import os
import subprocess
import sys
import time
import traceback
import zlib
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))

RESULTS = Path(__file__).parent / "results"
RAW = RESULTS / "raw" / "reliability"
NAME = "reliability"
#: seconds a group's subprocess may run before it counts as a hang
GROUP_TIMEOUT_S = 1500
#: statuses plan() may give a path (planner.py, certify.py)
STATUSES = ("certified", "infeasible", "not_converged", "violates_limits", "misses_waypoints", "inconsistent_knots")
#: limit sets no trajectory can meet, and the status they must end with
EXPECT_INFEASIBLE = ("infeasible_peak", "infeasible_rms", "outside")
#: kinds of path that must end infeasible: float32 rounds every ur5 position limit outwards (by up to 1.7e-7 rad)
EXPECT_INFEASIBLE_KINDS = ("float32_on_limit",)


@dataclasses.dataclass(frozen=True)
class Batch:
    """One tg.plan call: ``size`` paths (the group's) of one kind under one limit set."""

    limit_set: str
    kind: str = "random"  # random, stops, near_duplicate, on_limit, float32, float32_solve, long_window
    size: int = 0  # 0: the group's size


@dataclasses.dataclass(frozen=True)
class Group:
    name: str
    robot: str
    waypoints: int
    intervals: int
    size: int  # paths per batch (one compile per group)
    batches: tuple
    dtype: str = "float64"
    windows: str = "2.0"  # RMS window key of every limit set of the group

    @property
    def paths(self) -> int:
        return self.size * len(self.batches)


SOLVED = ("default", "A", "B", "loose", "tight")
INFEASIBLE = ("infeasible_peak", "infeasible_rms", "outside")


def _g(name, robot, wp, K, size, sets=SOLVED + INFEASIBLE, extra=(), **kw) -> Group:
    return Group(name, robot, wp, K, size, tuple(Batch(s) for s in sets) + tuple(extra), **kw)


HOSTILE = (Batch("default", "stops"), Batch("default", "near_duplicate"), Batch("default", "on_limit"),
           Batch("default", "float32"), Batch("rms_eq_peak"))


def groups() -> list:
    """Every group of the campaign, cheapest first (sizes from a pilot on a shared 2-core CPU)."""
    return [
        _g("ur5_2x4", "ur5", 2, 4, 8, extra=HOSTILE[:1] + HOSTILE[2:]),
        _g("ur10_2x4", "ur10", 2, 4, 8),
        _g("panda_2x4", "panda", 2, 4, 8, extra=(Batch("default", "on_limit"),)),
        _g("xarm7_2x4", "xarm7", 2, 4, 8),
        _g("ur5_3x4", "ur5", 3, 4, 8, extra=HOSTILE + (Batch("low_whole_rms"),)),
        _g("ur10_3x4", "ur10", 3, 4, 8, extra=(Batch("default", "stops"), Batch("default", "near_duplicate"))),
        _g("panda_3x4", "panda", 3, 4, 8, extra=HOSTILE),
        _g("xarm7_3x4", "xarm7", 3, 4, 8, extra=HOSTILE[:3]),
        _g("ur5_3x4_window60", "ur5", 3, 4, 4, sets=("default", "B", "tight"), windows="60.0",
           extra=(Batch("default", "stops"),)),
        _g("ur5_3x4_f32solve", "ur5", 3, 4, 4, sets=("default", "B"), extra=(Batch("default", "float32"),),
           dtype="float32"),
        _g("ur5_5x4", "ur5", 5, 4, 6, extra=(Batch("default", "stops"), Batch("default", "near_duplicate"))),
        _g("ur10_5x4", "ur10", 5, 4, 6),
        _g("panda_5x4", "panda", 5, 4, 6, extra=(Batch("default", "on_limit"),)),
        _g("xarm7_5x4", "xarm7", 5, 4, 6, extra=(Batch("default", "stops"),)),
        _g("ur5_8x4", "ur5", 8, 4, 4),
        _g("panda_8x4", "panda", 8, 4, 4),
        _g("ur10_4x6", "ur10", 4, 6, 4),
        _g("xarm7_4x6", "xarm7", 4, 6, 4),
        _g("ur5_3x8", "ur5", 3, 8, 4),
        _g("panda_3x10", "panda", 3, 10, 3),
        _g("ur10_12x4", "ur10", 12, 4, 3),
        _g("xarm7_12x6", "xarm7", 12, 6, 1, sets=("default", "B", "tight") + INFEASIBLE),
        _g("ur10_10x10", "ur10", 10, 10, 1, sets=("default", "B") + INFEASIBLE),
        _g("ur5_3x4_f32_on_limit", "ur5", 3, 4, 8, sets=(), extra=(Batch("default", "float32_on_limit"),)),
        _g("ur5_30x4", "ur5", 30, 4, 2, sets=("default",) + INFEASIBLE[:1], extra=(Batch("default", "stops"),)),
    ]


# ----------------------------------------------------------------------------- limit sets and paths


def limit_set(tg, robot, name: str, windows: str = "2.0", hold=None):
    """The limits of set ``name`` (module docstring); ``hold`` (pose, joint) for the infeasible sets."""
    w = windows
    frac = lambda whole, win: {"whole": whole, w: win}
    if name in ("default", "A", "outside", "rms_eq_peak", "low_whole_rms", "infeasible_peak", "infeasible_rms"):
        lim = tg.Limits.default(robot, velocity_rms=frac(0.6, 0.85), torque_rms=frac(0.6, 0.8))
    elif name == "B":
        lim = tg.Limits.default(robot, acceleration=25.0, velocity_rms=frac(0.95, 0.98), torque_rms=frac(0.15, 0.2))
    elif name == "loose":
        lim = tg.Limits.default(robot, acceleration=30.0, velocity_rms=frac(0.95, 0.99), torque_rms=frac(0.95, 0.99))
    elif name == "tight":
        lim = tg.Limits.default(robot, acceleration=2.0, velocity_rms=frac(0.5, 0.7), torque_rms=frac(0.25, 0.35))
        lim = dataclasses.replace(lim, velocity_peak=lim.velocity_peak * 0.3,
                                  velocity_rms={k: v * 0.3 for k, v in lim.velocity_rms.items()})
    else:
        raise ValueError(f"unknown limit set {name!r}")
    if name == "rms_eq_peak":
        lim = lim.peak_only(keep_structure=True)
    if name in ("infeasible_peak", "infeasible_rms", "low_whole_rms"):
        g, j = hold
        tp = lim.torque_peak.copy()
        trms = {k: np.asarray(v, float).copy() for k, v in lim.torque_rms.items()}
        if name == "infeasible_peak":
            tp[j] = 0.5 * g
            for v in trms.values():
                v[j] = min(v[j], tp[j])
        elif name == "infeasible_rms":
            trms[w][j] = 0.5 * g
            trms["whole"][j] = min(trms["whole"][j], trms[w][j])
        else:
            trms["whole"][j] = 0.1 * g
        lim = dataclasses.replace(lim, torque_peak=tp, torque_rms=trms)
    lim.validate(robot)
    return lim


def _rng(*key) -> np.random.Generator:
    return np.random.default_rng(zlib.crc32("/".join(map(str, key)).encode()))


def _gravity(robot, q) -> np.ndarray:
    from totgc_jax.robot.dynamics import inverse_dynamics64

    return np.abs(inverse_dynamics64(robot, np.asarray(q, float), 0.0, 0.0))


def _uniform(robot, rng, shape) -> np.ndarray:
    lo = np.maximum(robot.position_lower, -np.pi)
    hi = np.minimum(robot.position_upper, np.pi)
    return rng.uniform(lo, hi, size=shape + (robot.n,))


def _low_gravity(robot, lim, P, rng) -> np.ndarray:
    """Redraw waypoints of P until each one's gravity torque is <= 80% of the whole torque RMS limit."""
    cap = 0.8 * np.asarray(lim.torque_rms["whole"])
    for _ in range(2000):
        bad = np.any(_gravity(robot, P) > cap, axis=-1)
        if not bad.any():
            break
        P[bad] = _uniform(robot, rng, (int(bad.sum()),))
    return P


def hold_pose(robot, key) -> tuple:
    """(gravity torque g, joint j) of a seeded pose with a large gravity torque: the joint with the largest
    gravity/peak ratio over 200 random poses, at the pose where it is largest; and the pose."""
    Q = _uniform(robot, _rng("hold", key), (200,))
    ratio = _gravity(robot, Q) / np.asarray(robot.effort_limit)
    p, j = np.unravel_index(np.argmax(ratio), ratio.shape)
    return Q[p], float(_gravity(robot, Q[p])[j]), int(j)


def make_batch(tg, robot, group: Group, batch: Batch, index: int):
    """(limits, W (size, N+1, n), notes per path) of one batch, seeded by its group, index and names."""
    size = batch.size or group.size
    rng = _rng(group.name, index, batch.limit_set, batch.kind)
    q_hold, g_hold, j_hold = hold_pose(robot, group.name)
    lim = limit_set(tg, robot, batch.limit_set, group.windows, hold=(g_hold, j_hold))
    P = _uniform(robot, rng, (size, group.waypoints))
    if batch.limit_set in ("B", "tight"):
        P = _low_gravity(robot, lim, P, rng)
    notes = [""] * size
    if batch.limit_set == "infeasible_peak":
        P[:, 0] = q_hold
        notes = [f"starts where joint {j_hold} needs {g_hold:.4g} N m, twice its torque peak"] * size
    elif batch.limit_set == "infeasible_rms":
        P[:, -1] = q_hold
        notes = [f"ends where joint {j_hold} needs {g_hold:.4g} N m, twice its 2 s torque RMS limit"] * size
    elif batch.limit_set == "low_whole_rms":
        P[:, 0] = q_hold
        notes = [f"whole torque RMS of joint {j_hold}: a tenth of its gravity at the start"] * size
    elif batch.limit_set == "outside":
        lo, hi = np.asarray(lim.position_lower), np.asarray(lim.position_upper)
        for p in range(size):
            k, j = rng.integers(group.waypoints), rng.integers(robot.n)
            up = bool(rng.integers(2))
            P[p, k, j] = hi[j] + 1e-9 if up else lo[j] - 1e-9
            notes[p] = f"waypoint {k}, joint {j} 1e-9 rad {'above' if up else 'below'} its limit"
    N = group.waypoints
    if batch.kind == "stops":
        for p in range(size):
            if p == 0:
                P[p] = P[p, :1]  # every waypoint the same: a path that does not move
                notes[p] = "all waypoints equal"
            elif N >= 3 and p % 2:
                k = rng.integers(1, N - 1)
                P[p, k + 1] = P[p, k]
                notes[p] = f"stop: waypoint {k + 1} repeats waypoint {k}"
            else:
                k = rng.integers(0, N - 1)
                P[p, k + 1] = P[p, k]
                notes[p] = f"waypoint {k + 1} repeats waypoint {k}"
    elif batch.kind == "near_duplicate":
        for p in range(size):
            k = rng.integers(0, N - 1)
            if p % 2:
                P[p, k + 1] = P[p, k] + 1e-7 * rng.choice([-1.0, 1.0], size=robot.n)
                notes[p] = f"waypoints {k}, {k + 1}: every joint 1e-7 rad apart"
            else:
                P[p, k + 1] = P[p, k]
                P[p, k + 1, rng.integers(robot.n)] += 1e-7
                notes[p] = f"waypoints {k}, {k + 1}: one joint 1e-7 rad apart, the others equal"
    elif batch.kind in ("on_limit", "float32_on_limit"):
        lo, hi = np.asarray(lim.position_lower), np.asarray(lim.position_upper)
        for p in range(size):
            ks = [0, N - 1] if p == 0 else rng.choice(N, size=min(N, 1 + p % 3), replace=False)
            for k in ks:
                j = rng.integers(robot.n) if p else np.arange(robot.n)
                P[p, k, j] = hi[j] if (p + k) % 2 else lo[j]
            notes[p] = f"waypoints {sorted(int(k) for k in ks)} on a position limit" + (" (every joint)" if p == 0 else "")
    if batch.limit_set in ("B", "tight") and batch.kind != "random":
        P = _low_gravity(robot, lim, P, rng)
    if batch.kind == "float32":
        P = P.astype(np.float32)
        lim = dataclasses.replace(lim, **{f: getattr(lim, f).astype(np.float32) for f in
                                         ("position_lower", "position_upper", "velocity_peak",
                                          "acceleration_peak", "torque_peak")})
    elif batch.kind == "float32_on_limit":  # the limits stay float64: float32 rounds ur5's limits outwards
        P = P.astype(np.float32)
        notes = [n + "; waypoints in float32, limits in float64" for n in notes]
    return lim, P, notes


# ----------------------------------------------------------------------------- one group (subprocess)


def _finite(a) -> bool:
    return a is None or bool(np.all(np.isfinite(np.asarray(a, dtype=float))))


def path_record(tg, robot, lim, W, p) -> dict:
    """The outcome of one path, with every NaN check."""
    nan = []
    traj, cert = p.trajectory, p.certificate
    if p.status == "certified" and not np.isfinite(p.T):
        nan.append("T")
    if p.status != "infeasible" and not np.isfinite(p.T):
        nan.append("T")
    if traj is not None:
        nan += [k for k in ("t", "q", "qd", "qdd", "tau") if not _finite(getattr(traj, k))]
    if cert is not None:
        nan += [f"ratio {k}" for k, r in cert.ratios.items() if not _finite(r)]
        if not np.isfinite(cert.worst_ratio):
            nan.append("worst_ratio")
    recert = None
    if p.status == "certified":  # the certifier again, on the caller's waypoints in float64
        c = tg.certify(robot, lim, np.asarray(W, np.float64), traj)
        recert = c.status
    return dict(status=p.status, reason=p.reason, T=float(p.T), time_scale=float(p.time_scale),
                converged=bool(p.converged), outer=int(p.outer_iterations), inner=int(p.inner_iterations),
                warm_start_inner=int(p.warm_start_iterations),
                worst=cert.worst if cert is not None else None,
                worst_ratio=float(cert.worst_ratio) if cert is not None else None,
                recertified=recert, nan=sorted(set(nan)),
                trajectory=traj is not None, certificate=cert is not None)


def run_group(name: str) -> dict:
    import jax.numpy as jnp

    import totgc_jax as tg

    group = {g.name: g for g in groups()}[name]
    cache = os.environ.get("TOTGC_CACHE_DIR")
    tg.enable_compilation_cache()
    robot = tg.load_robot(group.robot)
    dtype = jnp.float32 if group.dtype == "float32" else jnp.float64
    out = dict(group=dataclasses.asdict(group), cache=cache, batches=[])
    start = time.perf_counter()
    for i, batch in enumerate(group.batches):
        t0 = time.perf_counter()
        rec = dict(limit_set=batch.limit_set, kind=batch.kind, paths=[], exception=None)
        try:
            lim, P, notes = make_batch(tg, robot, group, batch, i)
            rec["input_dtype"] = str(P.dtype)
            res = tg.plan(robot, lim, P, group.intervals, dtype=dtype)
            for j, p in enumerate(res.paths):
                rec["paths"].append(dict(path_record(tg, robot, lim, P[j], p), note=notes[j]))
        except Exception as e:  # counted, with its traceback, as a failure of every path of the batch
            rec["exception"] = dict(type=type(e).__name__, message=str(e), traceback=traceback.format_exc())
        rec["wall_s"] = time.perf_counter() - t0
        st = collections.Counter(p["status"] for p in rec["paths"])
        print(f"{name} [{i}] {batch.limit_set}/{batch.kind}: {rec['wall_s']:.1f}s {dict(st)}"
              + (f" EXCEPTION {rec['exception']['type']}: {rec['exception']['message'][:200]}" if rec["exception"] else ""),
              flush=True)
        out["batches"].append(rec)
    out["wall_s"] = time.perf_counter() - start
    out["load_average"] = os.getloadavg()
    out["commit"] = _commit()
    return out


# ----------------------------------------------------------------------------- driver


def _env() -> dict:
    env = dict(os.environ)
    root = str(Path(__file__).resolve().parents[1])
    env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    env.setdefault("TOTGC_CACHE_DIR", str(Path.home() / ".cache" / "totgc_jax" / "reliability"))
    return env


def run_groups(names, force: bool, timeout: float) -> None:
    RAW.mkdir(parents=True, exist_ok=True)
    for g in groups():
        if names and g.name not in names:
            continue
        f = RAW / f"{g.name}.json"
        if f.exists() and not force:
            print(f"{g.name}: done already ({f.name})", flush=True)
            continue
        t0 = time.perf_counter()
        cmd = [sys.executable, __file__, "group", g.name, "--out", str(f)]
        f.unlink(missing_ok=True)
        log, err = RAW / f"{g.name}.log", RAW / f"{g.name}.stderr"
        with open(log, "w") as out_f, open(err, "w") as err_f:  # the progress lines, as they come
            proc = subprocess.Popen(cmd, env=_env(), stdout=out_f, stderr=err_f, text=True)
            try:
                rc = proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
                rc = "timeout"
        wall = time.perf_counter() - t0
        stderr = err.read_text(errors="replace")
        err.unlink()
        sys.stdout.write(log.read_text(errors="replace"))
        proc_rec = dict(returncode=rc, wall_s=wall, traceback_in_stderr="Traceback" in stderr,
                        stderr_tail=stderr[-4000:])
        if rc != 0 or not f.exists():  # a crash or a hang: the whole group fails
            data = dict(group=dataclasses.asdict(g), batches=[], crashed=True)
        else:
            data = json.loads(f.read_text())
        data["process"] = proc_rec
        f.write_text(json.dumps(data, indent=1))
        print(f"{g.name}: rc {rc}, {wall:.0f}s, load {os.getloadavg()[0]:.1f}", flush=True)


def _text(b) -> str:
    return b.decode(errors="replace") if isinstance(b, bytes) else (b or "")


# ----------------------------------------------------------------------------- command line checks


def cli_checks() -> list:
    """`totgc plan`, `batch` and `check` on hostile inputs: exit status, stderr, files written."""
    import tempfile

    import totgc_jax as tg

    robot = tg.load_robot("ur5")
    d = Path(tempfile.mkdtemp(prefix="totgc_reliability_cli_"))
    lim = limit_set(tg, robot, "default")
    lim.to_json(d / "default.json")
    q_hold, g, j = hold_pose(robot, "cli")
    limit_set(tg, robot, "infeasible_peak", hold=(g, j)).to_json(d / "infeasible_peak.json")
    limit_set(tg, robot, "infeasible_rms", hold=(g, j)).to_json(d / "infeasible_rms.json")
    lo, hi = np.asarray(lim.position_lower), np.asarray(lim.position_upper)
    rng = _rng("cli")
    W = _uniform(robot, rng, (3,))
    on_limit = W.copy()
    on_limit[1] = hi
    on_limit[2, :3] = lo[:3]
    start_hold = W.copy()
    start_hold[0] = q_hold
    end_hold = W.copy()
    end_hold[-1] = q_hold
    outside = W.copy()
    outside[1, 2] = hi[2] + 1e-9
    stop = W.copy()
    stop[2] = stop[1]
    nan = W.copy()
    nan[1, 0] = np.nan
    np.savetxt(d / "on_limit.csv", on_limit, delimiter=",")
    np.savetxt(d / "start_hold.csv", start_hold, delimiter=",")
    np.savetxt(d / "end_hold.csv", end_hold, delimiter=",")
    np.savetxt(d / "outside.csv", outside, delimiter=",")
    np.savetxt(d / "stop.csv", stop, delimiter=",")
    np.savetxt(d / "nan.csv", nan, delimiter=",")
    np.save(d / "f32.npy", W.astype(np.float32))
    np.save(d / "batch.npy", np.stack([W, outside]))
    exe = [sys.executable, "-m", "totgc_jax.cli"]
    K = ["--intervals-per-segment", "4"]
    cases = [
        ("plan: waypoints on position limits", ["plan", "--limits", "default.json", "--waypoints", "on_limit.csv",
                                                "--out", "on_limit.npz"] + K, (0, 1), ["on_limit.npz"]),
        ("plan: a stop (repeated waypoint)", ["plan", "--limits", "default.json", "--waypoints", "stop.csv",
                                              "--out", "stop.npz"] + K, (0, 1), ["stop.npz"]),
        ("plan: float32 .npy waypoints", ["plan", "--limits", "default.json", "--waypoints", "f32.npy",
                                          "--out", "f32.json"] + K, (0, 1), ["f32.json"]),
        ("check: the trajectory planned through the position limits",
         ["check", "--limits", "default.json", "--waypoints", "on_limit.csv", "on_limit.npz"], (0, 1), []),
        ("plan: torque peak below the start pose's gravity", ["plan", "--limits", "infeasible_peak.json",
                                                              "--waypoints", "start_hold.csv", "--out", "x1.npz"] + K,
         (2,), []),
        ("plan: 2 s torque RMS below the end pose's gravity", ["plan", "--limits", "infeasible_rms.json",
                                                               "--waypoints", "end_hold.csv", "--out", "x2.npz"] + K,
         (2,), []),
        ("plan: waypoint 1e-9 rad outside a position limit", ["plan", "--limits", "default.json", "--waypoints",
                                                              "outside.csv", "--out", "x3.npz"] + K, (2,), []),
        ("plan: NaN waypoint", ["plan", "--waypoints", "nan.csv", "--out", "x4.npz"] + K, (2,), []),
        ("batch: one feasible path, one with a waypoint outside a position limit",
         ["batch", "--limits", "default.json", "--paths", "batch.npy", "--out", "batch.npz", "--quiet"] + K,
         (1,), ["batch.npz"]),
    ]
    env = _env()
    out = []
    for label, args, want, files in cases:
        before = set(os.listdir(d))
        t0 = time.perf_counter()
        try:
            p = subprocess.run(exe + args, cwd=d, env=env, capture_output=True, text=True, timeout=900)
            rc, stdout, stderr = p.returncode, p.stdout, p.stderr
        except subprocess.TimeoutExpired as e:
            rc, stdout, stderr = "timeout", _text(e.stdout), _text(e.stderr)
        new = sorted(set(os.listdir(d)) - before)
        ok = rc in want and "Traceback" not in stderr and (new == sorted(files) if rc == 2 or files else not new)
        if rc == 2:
            ok = ok and len(stderr.strip().splitlines()) == 1
        out.append(dict(case=label, command="totgc " + " ".join(args), exit=rc, expected=list(want),
                        written=new, expected_files=files, traceback="Traceback" in stderr,
                        stderr=stderr.strip()[-600:], stdout_tail=stdout.strip()[-300:],
                        wall_s=time.perf_counter() - t0, ok=bool(ok)))
        print(f"cli: {label}: exit {rc} {'ok' if ok else 'FAILED'} ({out[-1]['wall_s']:.0f}s)", flush=True)
    return out


# ----------------------------------------------------------------------------- report


def _commit() -> str:
    from planner_vs_ipopt import source_commit

    return source_commit()


def report(argv_cmd: str) -> dict:
    from planner_vs_ipopt import machine

    files = {f.stem: json.loads(f.read_text()) for f in sorted(RAW.glob("*.json")) if f.stem != "cli"}
    cli_file = RAW / "cli.json"
    cli = json.loads(cli_file.read_text()) if cli_file.exists() else None
    by_robot, by_set, by_kind = (collections.defaultdict(collections.Counter) for _ in range(3))
    failures, problems, not_certified, exceptions = [], [], [], []
    total = certified = solved = repaired = 0
    max_scale, by_kind_robot = 1.0, collections.defaultdict(collections.Counter)
    group_rows = []
    order = {g.name: i for i, g in enumerate(groups())}
    for gname in sorted(files, key=lambda n: order.get(n, 1e9)):
        data = files[gname]
        g = data["group"]
        proc = data.get("process", {})
        if data.get("crashed"):
            n = g["size"] * len(g["batches"])
            problems.append(dict(cls="crash or hang", group=gname, detail=f"rc {proc.get('returncode')}: "
                                 + proc.get("stderr_tail", "")[-300:]))
            by_robot[g["robot"]]["crashed"] += n
            total += n
            continue
        if proc.get("traceback_in_stderr"):
            problems.append(dict(cls="traceback in stderr", group=gname, detail=proc.get("stderr_tail", "")[-300:]))
        gstat = collections.Counter()
        for b in data["batches"]:
            key = f"{b['limit_set']}" + ("" if b["kind"] == "random" else f"/{b['kind']}")
            if b["exception"]:
                n = g["size"]
                exceptions.append(dict(group=gname, batch=key, **{k: b["exception"][k] for k in ("type", "message")}))
                problems.append(dict(cls="exception", group=gname, detail=f"{key}: {b['exception']['type']}: "
                                     f"{b['exception']['message'][:300]}"))
                by_robot[g["robot"]]["exception"] += n
                by_set[b["limit_set"]]["exception"] += n
                total += n
                gstat["exception"] += n
                continue
            for i, p in enumerate(b["paths"]):
                total += 1
                st = p["status"]
                by_robot[g["robot"]][st] += 1
                by_set[b["limit_set"]][st] += 1
                by_kind[b["kind"]][st] += 1
                gstat[st] += 1
                where = dict(group=gname, robot=g["robot"], waypoints=g["waypoints"], intervals=g["intervals"],
                             limit_set=b["limit_set"], kind=b["kind"], path=i, status=st, reason=p["reason"],
                             note=p.get("note", ""), worst_ratio=p["worst_ratio"], T=p["T"])
                solved += st != "infeasible"
                repaired += p["time_scale"] > 1.0
                max_scale = max(max_scale, p["time_scale"])
                if st == "certified":
                    certified += 1
                else:
                    not_certified.append(where)
                if st not in STATUSES:
                    problems.append(dict(cls="unknown status", **where))
                if st != "certified" and not p["reason"]:
                    problems.append(dict(cls="missing reason", **where))
                if p["nan"]:
                    problems.append(dict(cls="NaN in output", detail=", ".join(p["nan"]), **where))
                if (b["limit_set"] in EXPECT_INFEASIBLE or b["kind"] in EXPECT_INFEASIBLE_KINDS) and st != "infeasible":
                    problems.append(dict(cls="wrong status (expected infeasible)", **where))
                if st == "certified" and p.get("recertified") != "certified":
                    problems.append(dict(cls="certified, but the certifier disagrees", detail=p.get("recertified"),
                                         **where))
        group_rows.append(dict(group=gname, robot=g["robot"], waypoints=g["waypoints"], intervals=g["intervals"],
                               size=g["size"], batches=len(g["batches"]), dtype=g.get("dtype", "float64"),
                               windows=g.get("windows", "2.0"),
                               statuses=dict(gstat), wall_s=proc.get("wall_s"), returncode=proc.get("returncode"),
                               load_average=data.get("load_average"), commit=data.get("commit")))
    if cli is not None:
        for c in cli["cases"]:
            if not c["ok"]:
                problems.append(dict(cls="CLI", detail=f"{c['case']}: exit {c['exit']} (expected {c['expected']}), "
                                     f"written {c['written']}, traceback {c['traceback']}: {c['stderr'][-200:]}"))
    wall = sum(r["wall_s"] or 0 for r in group_rows) + (sum(c["wall_s"] for c in cli["cases"]) if cli else 0)
    out = dict(command=argv_cmd, date=datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
               commit=_commit(), machine=machine(), load_average_per_group={r["group"]: r["load_average"] for r in group_rows},
               wall_s=wall, paths=total, certified=certified, solved=solved, repaired=repaired,
               max_time_scale=max_scale, groups=len(group_rows),
               by_robot={k: dict(v) for k, v in sorted(by_robot.items())},
               by_limit_set={k: dict(v) for k, v in by_set.items()},
               by_kind={k: dict(v) for k, v in by_kind.items()},
               problems=problems, exceptions=exceptions, not_certified=not_certified, group_rows=group_rows,
               cli=cli["cases"] if cli else None)
    (RESULTS / f"{NAME}.json").write_text(json.dumps(out, indent=1))
    (RESULTS / f"{NAME}.md").write_text("\n".join(_markdown(out)) + "\n")
    print("\n".join(_markdown(out)[:40]))
    return out


def _table(counts: dict, label: str) -> list:
    cols = [s for s in STATUSES + ("exception", "crashed") if any(s in c for c in counts.values())]
    cols += sorted({s for c in counts.values() for s in c} - set(cols))
    lines = [f"| {label} | " + " | ".join(cols) + " | total |", "|---|" + "---:|" * (len(cols) + 1)]
    for k, c in counts.items():
        lines.append(f"| {k} | " + " | ".join(str(c.get(s, 0)) for s in cols) + f" | {sum(c.values())} |")
    tot = collections.Counter()
    for c in counts.values():
        tot.update(c)
    lines.append("| all | " + " | ".join(str(tot.get(s, 0)) for s in cols) + f" | {sum(tot.values())} |")
    return lines


def _markdown(out: dict) -> list:
    m = out["machine"]
    loads = [v for v in out["load_average_per_group"].values() if v]
    md = [f"# Reliability campaign: {out['paths']} paths, {out['certified']} certified", "",
          f"- command: `{out['command']}`", f"- date: {out['date']}; commit: {out['commit']}",
          f"- machine: {m['cores']} cores, {m['cpu']}, shared with other jobs (the solver processes ran at nice 15); "
          f"1-min load average at the end of each group: {min(l[0] for l in loads):.1f} to {max(l[0] for l in loads):.1f}"
          if loads else "- machine: not recorded",
          f"- wall time: {out['wall_s'] / 60:.1f} min, the sum over {out['groups']} groups (one subprocess and one "
          "solver compile each, or a compiled solver loaded from the cache) and the command-line checks",
          "- limit sets, hostile batches and groups: the docstring of `benchmarks/reliability.py`",
          f"- {out['solved']} paths reached the solver (the others were found infeasible before it); "
          f"{out['repaired']} certified after a uniform slow-down (largest factor {out['max_time_scale']:.4f})",
          "- expected: `certified` for default, A, B, loose, tight, rms_eq_peak and the hostile paths under them; "
          "`infeasible` with its reason for infeasible_peak, infeasible_rms, outside and float32 waypoints on a "
          "ur5 position limit; low_whole_rms has no proof of infeasibility (the whole-motion RMS covers only "
          "the motion), so a failure with its worst ratio is the expected outcome there", "",
          f"**Problems found: {len(out['problems'])}** (exceptions, tracebacks, NaN in an output, a failure without a "
          "reason, a status other than `infeasible` for a set no trajectory can meet, a crash or a hang, a "
          "certified path the certifier rejects on a second look, a command-line case with the wrong exit status, "
          "a traceback or a file written on error).", ""]
    for p in out["problems"]:
        md.append(f"- {p['cls']}: " + ", ".join(f"{k} {v}" for k, v in p.items() if k != "cls"))
    md += ["", "## Statuses per robot", ""] + _table(out["by_robot"], "robot")
    md += ["", "## Statuses per limit set", ""] + _table(out["by_limit_set"], "limit set")
    md += ["", "## Statuses per kind of path", ""] + _table(out["by_kind"], "kind")
    md += ["", "## Groups", "", "| group | robot | waypoints x intervals | paths per batch | batches | solve dtype | "
           "window (s) | statuses | wall (s) | load | commit |", "|---|---|---|---:|---:|---|---|---|---:|---|---|"]
    for r in out["group_rows"]:
        md.append(f"| {r['group']} | {r['robot']} | {r['waypoints']} x {r['intervals']} | {r['size']} | {r['batches']} "
                  f"| {r['dtype']} | {r['windows']} | {r['statuses']} | {r['wall_s']:.0f} | "
                  f"{', '.join(f'{x:.1f}' for x in r['load_average']) if r['load_average'] else '-'} | "
                  f"{r['commit'] or 'not recorded'} |")
    if out["cli"]:
        md += ["", "## Command line", "", "| case | exit (expected) | files written | traceback | stderr |",
               "|---|---|---|---|---|"]
        for c in out["cli"]:
            err = c["stderr"].splitlines()[-1][:160] if c["stderr"] else ""
            md.append(f"| {c['case']} | {c['exit']} ({'/'.join(map(str, c['expected']))}) {'ok' if c['ok'] else 'FAILED'} "
                      f"| {', '.join(c['written']) or 'none'} | {'yes' if c['traceback'] else 'no'} | {err.replace('|', '/')} |")
    md += ["", f"## Every path not certified ({len(out['not_certified'])})", "",
           "| group | limit set / kind | path | status | reason | note |", "|---|---|---:|---|---|---|"]
    for p in out["not_certified"]:
        md.append(f"| {p['group']} | {p['limit_set']} / {p['kind']} | {p['path']} | {p['status']} | "
                  f"{p['reason'].replace('|', '/')} | {p['note']} |")
    return md


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="run the groups not yet done, the CLI checks, then the report")
    r.add_argument("--groups", nargs="*", default=None, help="only these groups")
    r.add_argument("--force", action="store_true", help="rerun groups already done")
    r.add_argument("--timeout", type=float, default=GROUP_TIMEOUT_S, help="seconds per group before it is a hang")
    r.add_argument("--no-cli", action="store_true", help="skip the command-line checks")
    g = sub.add_parser("group", help="one group (run by `run` in a subprocess)")
    g.add_argument("name")
    g.add_argument("--out", required=True)
    sub.add_parser("cli", help="the command-line checks alone")
    sub.add_parser("report", help="merge the raw files into benchmarks/results/reliability.{md,json}")
    sub.add_parser("list", help="the groups")
    args = ap.parse_args(argv)
    if args.cmd == "group":
        Path(args.out).write_text(json.dumps(run_group(args.name), indent=1))
    elif args.cmd == "list":
        for gr in groups():
            print(f"{gr.name}: {gr.robot} {gr.waypoints}x{gr.intervals}, {gr.size} x {len(gr.batches)} = {gr.paths} "
                  f"paths ({', '.join(b.limit_set + ('' if b.kind == 'random' else '/' + b.kind) for b in gr.batches)})")
        print("total", sum(gr.paths for gr in groups()))
    else:
        if args.cmd == "run":
            run_groups(args.groups, args.force, args.timeout)
        if args.cmd == "cli" or (args.cmd == "run" and not args.no_cli):
            RAW.mkdir(parents=True, exist_ok=True)
            (RAW / "cli.json").write_text(json.dumps(dict(cases=cli_checks()), indent=1))
        report("python benchmarks/reliability.py run")


if __name__ == "__main__":
    main()
