"""Command line: totgc plan | batch | check | demo (CONTRACT section 5).

Exit status 0 on success, 1 when a path is not certified, 2 on bad input; errors
are one line on stderr, never a traceback.
"""
from __future__ import annotations

import argparse
import os
import sys
from importlib import resources
from pathlib import Path

import numpy as np

EXIT_OK, EXIT_NOT_CERTIFIED, EXIT_BAD_INPUT = 0, 1, 2


class InputError(Exception):
    """Bad input: reported as one line, exit status 2."""


def _load_waypoints(path: str, batch: bool = False) -> np.ndarray:
    p = Path(path)
    if not p.is_file():
        raise InputError(f"waypoints file not found: {path}")
    try:
        if p.suffix.lower() == ".npy":
            W = np.load(p, allow_pickle=False)
        else:
            W = np.loadtxt(p, delimiter=",", comments="#", ndmin=2)
    except Exception as e:
        raise InputError(f"cannot read waypoints {path}: {e}") from None
    want = 3 if batch else 2
    if W.ndim != want:
        raise InputError(f"{path}: expected an array of shape {'(B, N+1, n)' if batch else '(N+1, n)'}, got {W.shape}")
    return np.asarray(W, dtype=float)


def _setup(args):
    """Robot and limits from the command line (limits default to Limits.default)."""
    import totgc_jax as tg

    robot = tg.load_robot(args.robot)
    limits = tg.Limits.from_json(args.limits) if args.limits else tg.Limits.default(robot)
    limits.validate(robot)
    return tg, robot, limits


def _enable_compilation_cache() -> None:
    """JAX's persistent compilation cache in a user cache folder (TOTGC_CACHE_DIR overrides)."""
    import jax

    folder = os.environ.get("TOTGC_CACHE_DIR") or os.path.join(
        os.environ.get("XDG_CACHE_HOME", os.path.expanduser("~/.cache")), "totgc_jax", "jax")
    os.makedirs(folder, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", folder)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)


def _report(result) -> str:
    line = f"T = {result.T:.4f} s, status {result.status}"
    if result.time_scale > 1.0:
        line += f" (slowed down x{result.time_scale:.4f} to certify)"
    if result.reason:
        line += f": {result.reason}"
    return line


def cmd_plan(args) -> int:
    tg, robot, limits = _setup(args)
    W = _load_waypoints(args.waypoints)
    result = tg.plan(robot, limits, W, args.intervals_per_segment)
    if result.trajectory is None:
        raise InputError(f"infeasible: {result.reason}")
    result.trajectory.save(args.out)
    print(_report(result))
    print(f"wrote {args.out}")
    return EXIT_OK if result.certified else EXIT_NOT_CERTIFIED


def cmd_batch(args) -> int:
    tg, robot, limits = _setup(args)
    P = _load_waypoints(args.paths, batch=True)
    result = tg.plan(robot, limits, P, args.intervals_per_segment)
    result.save(args.out)
    ok = sum(s == "certified" for s in result.status)
    print(f"{ok}/{len(result)} certified, median T = {np.nanmedian(result.T):.4f} s; wrote {args.out}")
    for i, p in enumerate(result.paths):
        if not p.certified:
            print(f"path {i}: {p.status}: {p.reason}")
    return EXIT_OK if ok == len(result) else EXIT_NOT_CERTIFIED


def cmd_check(args) -> int:
    tg, robot, limits = _setup(args)
    W = _load_waypoints(args.waypoints)
    try:
        traj = tg.Trajectory.load(args.trajectory)
    except FileNotFoundError:
        raise InputError(f"trajectory file not found: {args.trajectory}") from None
    except Exception as e:
        raise InputError(f"cannot read trajectory {args.trajectory}: {e}") from None
    if traj.n != robot.n:
        raise InputError(f"trajectory has {traj.n} joints, robot {robot.name} has {robot.n}")
    cert = tg.certify(robot, limits, W, traj)
    print(cert)
    return EXIT_OK if cert.certified else EXIT_NOT_CERTIFIED


def cmd_demo(args) -> int:
    import totgc_jax as tg

    robot = tg.load_robot("ur5")
    W = np.loadtxt(resources.files("totgc_jax") / "data" / "package_sorting_ur5.csv", delimiter=",", ndmin=2)
    limits = tg.Limits.default(robot)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    print(f"robot {robot.name}, {len(W)} waypoints (package sorting), intervals per segment {args.intervals_per_segment}")
    rows = []
    for name, lim in (("TOTG-C (peak + RMS)", limits), ("TOTG-C peak limits only", limits.peak_only())):
        r = tg.plan(robot, lim, W, args.intervals_per_segment)
        full = tg.certify(robot, limits, W, r.trajectory)  # judged against all limits
        rows.append((name, r, full))
        r.trajectory.save(out / f"{'totgc' if lim is limits else 'totgc_peak_only'}.npz")
    keys = list(rows[0][2].ratios)
    joint = int(np.argmax(np.max(np.stack([rows[1][2].ratios[k] for k in keys]), axis=0)))
    print(f"\nratios to each limit for the most loaded joint ({robot.joint_names[joint]}); * = violated")
    print(f"{'planner':26s} {'T [s]':>7s} " + " ".join(f"{k:>19s}" for k in keys))
    for name, r, full in rows:
        cells = " ".join(f"{full.ratios[k][joint]:18.3f}{'*' if full.ratios[k][joint] > 1.001 else ' '}" for k in keys)
        print(f"{name:26s} {r.T:7.3f} {cells}")
    print(f"\nwrote trajectories to {out}/")
    return EXIT_OK


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="totgc", description="Time-optimal trajectories under peak and RMS limits.")
    sub = p.add_subparsers(dest="command", required=True)

    def common(sp, waypoints=True):
        sp.add_argument("--robot", default="ur5", help="built-in name (ur5, ur10, panda, xarm7) or URDF path")
        sp.add_argument("--limits", help="limits JSON (CONTRACT section 4); default: Limits.default(robot)")
        if waypoints:
            sp.add_argument("--waypoints", required=True, help="waypoints .csv or .npy, shape (N+1, n)")
        sp.add_argument("--intervals-per-segment", type=int, default=10)

    sp = sub.add_parser("plan", help="plan one path")
    common(sp)
    sp.add_argument("--out", required=True, help="trajectory .npz")
    sp.set_defaults(func=cmd_plan)
    sp = sub.add_parser("batch", help="plan a batch of paths")
    common(sp, waypoints=False)
    sp.add_argument("--paths", required=True, help=".npy of shape (B, N+1, n)")
    sp.add_argument("--out", required=True, help="batch .npz")
    sp.set_defaults(func=cmd_batch)
    sp = sub.add_parser("check", help="certify a trajectory")
    common(sp)
    sp.add_argument("trajectory", help="trajectory .npz")
    sp.set_defaults(func=cmd_check)
    sp = sub.add_parser("demo", help="plan the built-in package-sorting path and compare")
    sp.add_argument("--out", default="totgc_out", help="output folder")
    sp.add_argument("--intervals-per-segment", type=int, default=10)
    sp.set_defaults(func=cmd_demo)
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        _enable_compilation_cache()
        return args.func(args)
    except (InputError, ValueError, OSError) as e:
        print(f"totgc: error: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT


if __name__ == "__main__":
    sys.exit(main())
