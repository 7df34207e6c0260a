"""Command line: totgc plan | batch | check | demo (docs/cli.md).

Exit status 0 on success, 1 when a path is not certified, 2 on bad input; errors
are one line on stderr, never a traceback, and nothing is written: every input is
checked before planning, outputs are written last.
"""
from __future__ import annotations

import argparse
import math
import os
import sys
import threading
import time
import warnings
from importlib import resources
from pathlib import Path

import numpy as np

from .cache import enable_compilation_cache  # noqa: F401  (also totgc_jax.enable_compilation_cache)

_START = time.perf_counter()  # the process's start, near enough: the entry point imports this module first
EXIT_OK, EXIT_NOT_CERTIFIED, EXIT_BAD_INPUT = 0, 1, 2
FORMATS = ("npz", "csv", "json")
#: the demo's built-in path and limits (package data)
DEMO_WAYPOINTS = "package_sorting_ur5.csv"
DEMO_LIMITS = "package_sorting_ur5_limits.json"
#: the payload of `totgc demo --payload` (a package on the segments from the pick to the place)
DEMO_PAYLOAD = "package_sorting_ur5_payload.json"
#: intervals per segment of the demo (compile time grows little with it, solve time a lot)
DEMO_INTERVALS = 4
#: the demo solves without the peak-only warm start by default: one ALM run in the compiled solver instead
#: of two (compiles in about 2/3 of the time; on its path, the same T to 0.01%); --warm-start restores it
DEMO_WARM_START = False
#: largest --intervals-per-segment and --rate, and most samples in a csv/json export: beyond them a typo
#: (an extra zero or three) would exhaust memory or overflow instead of giving a one-line error
MAX_INTERVALS_PER_SEGMENT = 1000
MAX_RATE_HZ = 1e6
MAX_SAMPLES = 1_000_000


class InputError(Exception):
    """Bad input: reported as one line, exit status 2."""


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (exit status 2), like every other bad input."""

    def error(self, message):  # noqa: D102
        message = " ".join(message.split())  # one line, whatever the arguments hold (a newline, ...)
        print(f"totgc: error: {message} (see {self.prog} --help)", file=sys.stderr)
        raise SystemExit(EXIT_BAD_INPUT)


def _positive(text: str, most: float = math.inf) -> float:
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text[:40]!r}") from None
    if not (math.isfinite(x) and x > 0):
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text[:40]}")
    if x > most:
        raise argparse.ArgumentTypeError(f"must be at most {most:g}, got {text[:40]}")
    return x


def _rate(text: str) -> float:
    return _positive(text, MAX_RATE_HZ)


def _positive_int(text: str, most: int = None) -> int:
    try:
        k = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text[:40]!r}") from None
    if k < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {k}")
    if most is not None and k > most:
        raise argparse.ArgumentTypeError(f"must be at most {most}, got {text[:40]}")
    return k


def _intervals(text: str) -> int:
    return _positive_int(text, MAX_INTERVALS_PER_SEGMENT)


# ----------------------------------------------------------------------------- inputs


def _load_array(path: str, what: str) -> np.ndarray:
    p = Path(path)
    if not p.exists():
        raise InputError(f"{what} file not found: {path}")
    if not p.is_file():
        raise InputError(f"{what} path is not a file: {path}")
    try:
        if p.suffix.lower() == ".npy":
            A = np.load(p, allow_pickle=False)
        else:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # "input contained no data": reported below
                A = np.loadtxt(p, delimiter=",", comments="#", ndmin=2)
    except Exception as e:  # numpy raises ValueError, OSError, UnicodeDecodeError, ...
        msg = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise InputError(f"cannot read {what} {path}: {msg}") from None
    if not isinstance(A, np.ndarray):  # np.load of a zip archive (an .npz named .npy)
        A.close()
        raise InputError(f"cannot read {what} {path}: an .npz archive, not a .npy array")
    if A.dtype.kind not in "iuf":  # complex too: its imaginary part would be dropped
        raise InputError(f"{what} {path}: expected real numbers, got an array of {A.dtype}")
    return np.asarray(A, dtype=float)


def _check_waypoints(robot, limits, W: np.ndarray, label: str, batch: bool = False, check_rest: bool = True) -> None:
    """One-line InputError for every malformed or infeasible path (docs/limits.md, docs/files.md)."""
    from .planner import infeasibility

    want = "(B, N+1, n)" if batch else "(N+1, n)"
    if W.size == 0:
        raise InputError(f"{label}: empty path (no waypoints)")
    if W.ndim != (3 if batch else 2):
        raise InputError(f"{label}: expected an array of shape {want} with n = {robot.n}, got shape {W.shape}")
    if W.shape[-1] != robot.n:
        raise InputError(f"{label}: waypoints have {W.shape[-1]} joints, robot {robot.name} has {robot.n}")
    if W.shape[-2] < 2:
        raise InputError(f"{label}: a path needs at least 2 waypoints, got {W.shape[-2]}")
    bad = np.argwhere(~np.isfinite(W))
    if bad.size:
        where = ", ".join(f"{k} {i}" for k, i in zip(("path", "waypoint", "joint")[-W.ndim:], bad[0]))
        raise InputError(f"{label}: NaN or inf at {where}")
    if limits.tool_speed is not None:
        try:
            limits.tool_speed.check_segments(W.shape[-2] - 1)
        except ValueError as e:
            raise InputError(f"{label}: limits: {e}") from None
    if not batch and check_rest:
        reason = infeasibility(robot, limits, W)
        if reason:
            raise InputError(f"{label}: {reason}")


def _setup(args):
    """Robot and limits from the command line (limits default to Limits.default)."""
    import totgc_jax as tg

    robot = tg.load_robot(args.robot)
    if args.limits:
        if not Path(args.limits).is_file():
            raise InputError(f"limits file not found: {args.limits}")
        limits = tg.Limits.from_json(args.limits)
    else:
        limits = tg.Limits.default(robot)
    limits.validate(robot)
    return tg, robot, limits


def _load_payload(path, robot, N: int):
    """The payload of every segment from a payload JSON file (docs/files.md), checked against the
    robot (frame); None without a file. The robot to plan with: ``robot`` or it carrying the payloads."""
    from .robot import payload as P

    if not path:
        return None, robot
    if not Path(path).is_file():
        raise InputError(f"payload file not found: {path}")
    try:
        payloads = P.payloads_from_json(path, N)
        return payloads, P.load(robot, payloads, N)
    except P.PayloadError as e:
        msg = str(e)
        raise InputError(msg if msg.startswith("payload file") else f"payload file {path}: {msg}") from None


def _check_output(path, what: str) -> Path:
    """An output path whose folder exists (checked before planning, written after)."""
    p = Path(path)
    if p.is_dir():
        raise InputError(f"{what} {path} is a folder, not a file")
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.is_dir():
        raise InputError(f"folder of the {what} does not exist: {parent}")
    if not os.access(parent, os.W_OK):
        raise InputError(f"folder of the {what} is not writable: {parent}")
    return p


def _load_trajectory(tg, path: str, robot, W: np.ndarray):
    p = Path(path)
    if not p.is_file():
        raise InputError(f"trajectory file not found: {path}")
    try:
        with warnings.catch_warnings():  # complex arrays: an error, not their imaginary parts dropped
            warnings.simplefilter("error", np.exceptions.ComplexWarning)
            traj = tg.Trajectory.load(p)
    except Exception as e:
        msg = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise InputError(f"cannot read trajectory {path}: {msg}") from None
    if traj.n != robot.n:
        raise InputError(f"trajectory {path} has {traj.n} joints, robot {robot.name} has {robot.n}")
    for k in ("t", "q", "qd", "qdd", "tau"):
        if not np.all(np.isfinite(getattr(traj, k))):
            raise InputError(f"trajectory {path}: NaN or inf in {k}")
    if traj.M < 1 or not np.all(np.diff(traj.t) > 0):
        raise InputError(f"trajectory {path}: knot times must increase strictly, with at least one interval")
    if len(traj.waypoint_index) != len(W):
        raise InputError(f"trajectory {path} passes {len(traj.waypoint_index)} waypoints, the waypoints file has {len(W)}")
    return traj


# ----------------------------------------------------------------------------- shared


class CompileTimer:
    """Seconds spent compiling (tracing, lowering, XLA or loading from the persistent cache), summed
    over threads, while the ``with`` block runs (JAX's monitoring events)."""

    _EVENTS = ("/jax/core/compile/jaxpr_trace_duration", "/jax/core/compile/jaxpr_to_mlir_module_duration",
               "/jax/core/compile/backend_compile_duration")

    def __init__(self):
        self.seconds = 0.0
        self._lock = threading.Lock()

    def __enter__(self):
        import jax

        jax.monitoring.register_event_duration_secs_listener(self._listen)
        return self

    def __exit__(self, *exc):
        import jax

        jax.monitoring.unregister_event_duration_listener(self._listen)

    def _listen(self, event, duration, **kwargs):
        if event in self._EVENTS:
            with self._lock:
                self.seconds += duration


def _timed(fn, *args, **kwargs):
    """(fn(*args, **kwargs), seconds it took)."""
    t0 = time.perf_counter()
    return fn(*args, **kwargs), time.perf_counter() - t0


def _in_thread(fn, *args, **kwargs):
    """Run fn(*args, **kwargs) in a daemon thread; returns a function that waits for it and gives
    (its result, seconds) or raises its exception."""
    out = {}

    def run():
        try:
            out["result"] = _timed(fn, *args, **kwargs)
        except BaseException as e:  # re-raised in the caller's thread
            out["error"] = e

    thread = threading.Thread(target=run, daemon=True)
    thread.start()

    def result():
        thread.join()
        if "error" in out:
            raise out["error"]
        return out["result"]

    return result


def _check_samples(T: float, rate: float, what: str) -> None:
    """InputError before writing an export of more than MAX_SAMPLES samples (T s at ``rate`` Hz)."""
    if T * rate > MAX_SAMPLES:
        raise InputError(f"{what}: {T:.4g} s at {rate:g} Hz is {T * rate:.3g} samples, more than {MAX_SAMPLES}; "
                         f"lower --rate or write npz")


def _report(result) -> str:
    line = f"T = {result.T:.4f} s, status {result.status}"
    if result.time_scale > 1.0:
        line += f" (slowed down x{result.time_scale:.4f} to certify)"
    if result.reason:
        line += f": {result.reason}"
    return line


def _save_plot(fig, path) -> None:
    fig.savefig(path, dpi=110)


# ----------------------------------------------------------------------------- commands


def cmd_plan(args) -> int:
    tg, robot, limits = _setup(args)
    W = _load_array(args.waypoints, "waypoints")
    _check_waypoints(robot, limits, W, args.waypoints, check_rest=False)
    payload, loaded = _load_payload(args.payload, robot, len(W) - 1)
    _check_waypoints(loaded, limits, W, args.waypoints)
    out = _check_output(args.out, "output")
    from .trajectory import format_from_path

    fmt = args.format or format_from_path(out)
    plot = _check_output(args.plot, "plot") if args.plot else None
    result = tg.plan(robot, limits, W, args.intervals_per_segment, payload=payload)
    if result.trajectory is None:
        raise InputError(f"infeasible: {result.reason}")
    fig = None
    if plot is not None:
        from .plots import trajectory_figure

        fig = trajectory_figure(robot, limits, W, result.trajectory, result.certificate)
    if fmt != "npz":
        _check_samples(result.trajectory.T, args.rate, str(out))
    result.trajectory.save(out, format=fmt, robot=robot, rate_hz=args.rate)
    print(_report(result))
    print(f"wrote {out} ({fmt}{f', sampled at {args.rate:g} Hz' if fmt != 'npz' else ''})")
    if fig is not None:
        _save_plot(fig, plot)
        print(f"wrote {plot}")
    return EXIT_OK if result.certified else EXIT_NOT_CERTIFIED


def cmd_batch(args) -> int:
    tg, robot, limits = _setup(args)
    from .planner import PlanResult, infeasibilities

    if args.ray is not None and args.processes:
        raise InputError("--ray and --processes: choose one")
    P = _load_array(args.paths, "paths")
    _check_waypoints(robot, limits, P, args.paths, batch=True)
    payload, loaded = _load_payload(args.payload, robot, P.shape[1] - 1)
    out = _check_output(args.out, "output")
    plot = _check_output(args.plot, "plot") if args.plot else None
    reasons = infeasibilities(loaded, limits, P)
    if all(reasons):
        raise InputError(f"{args.paths}: no path is feasible; path 0: {reasons[0]}")
    show = not args.quiet and sys.stderr.isatty()
    carry = {} if payload is None else {"payload": payload}
    chunk_size = args.chunk_size or (1 if args.processes else 64)
    if args.ray is not None:  # one Ray task per chunk (totgc_jax/distributed.py)
        from .distributed import import_ray, plan_ray

        try:
            import_ray()
        except ImportError as e:
            raise InputError(f"--ray: {e}") from None
        result = plan_ray(robot, limits, P, args.intervals_per_segment, chunk_size=chunk_size,
                          address=args.ray or None, cpus_per_task=args.ray_cpus_per_task, progress=show, **carry)
    elif args.processes:  # one task per chunk in local worker processes, one per core
        result = tg.plan_processes(robot, limits, P, args.intervals_per_segment, processes=args.processes,
                                   chunk_size=chunk_size, progress=show, **carry)
    else:
        results = []  # plan_chunks pads the last chunk: every chunk reuses one compiled solver
        for _, chunk in tg.plan_chunks(robot, limits, P, args.intervals_per_segment, chunk_size=chunk_size,
                                       progress=show, **carry):
            results.extend(chunk.paths)
        result = PlanResult(tuple(results))
    fig = None
    if plot is not None:
        from .plots import batch_figure

        fig = batch_figure(result)
    result.save(out)
    ok = sum(s == "certified" for s in result.status)
    print(f"{ok}/{len(result)} certified, median T = {np.nanmedian(result.T):.4f} s; wrote {out}")
    for i, p in enumerate(result.paths):
        if not p.certified:
            print(f"path {i}: {p.status}: {p.reason}")
    if fig is not None:
        _save_plot(fig, plot)
        print(f"wrote {plot}")
    return EXIT_OK if ok == len(result) else EXIT_NOT_CERTIFIED


def cmd_check(args) -> int:
    tg, robot, limits = _setup(args)
    W = _load_array(args.waypoints, "waypoints")
    _check_waypoints(robot, limits, W, args.waypoints, check_rest=False)
    traj = _load_trajectory(tg, args.trajectory, robot, W)
    payload, loaded = _load_payload(args.payload, robot, len(W) - 1)
    if payload is not None:  # check against the stated payload, not the one the file records
        import dataclasses

        traj = dataclasses.replace(traj, payload=payload)
    _check_waypoints(traj.dynamics(robot), limits, W, args.waypoints)
    plot = _check_output(args.plot, "plot") if args.plot else None
    cert = tg.certify(robot, limits, W, traj)
    print(cert)
    if plot is not None:
        from .plots import trajectory_figure

        _save_plot(trajectory_figure(robot, limits, W, traj, cert), plot)
        print(f"wrote {plot}")
    return EXIT_OK if cert.certified else EXIT_NOT_CERTIFIED


def cmd_demo(args) -> int:
    with CompileTimer() as timer:
        return _demo(args, timer)


def _demo(args, timer) -> int:
    import totgc_jax as tg

    from .baselines.toppra import ToppraError, plan_toppra, reduced_peak_toppra
    from .report import evaluate, most_loaded_joint, payload_table, tables

    data = resources.files("totgc_jax") / "data"
    robot = tg.load_robot(args.robot)
    with resources.as_file(data / DEMO_LIMITS) as p:
        limits = tg.Limits.from_json(args.limits or p)
    limits.validate(robot)
    with resources.as_file(data / DEMO_WAYPOINTS) as p:
        W = _load_array(args.waypoints or str(p), "waypoints")
    _check_waypoints(robot, limits, W, args.waypoints or DEMO_WAYPOINTS)
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise InputError(f"output folder {out} exists and is not a folder")
    K = args.intervals_per_segment
    print(f"robot {robot.name} ({robot.n} joints), {len(W)} waypoints"
          f"{' (package sorting: a pick, places across a conveyor)' if not args.waypoints else ''}, "
          f"TOTG-C with {K} intervals per segment{', peak-only warm start' if args.warm_start else ''}; "
          f"limits: {args.limits or 'built-in ' + DEMO_LIMITS}")

    # TOPP-RA (NumPy and Pinocchio, nothing compiled) and the peak-only plan run in threads beside the TOTG-C
    # plan: both plans wait for the one compilation of the solver, then solve at the same time
    def run_toppra():
        baseline = {}
        for key, fn in (("full", plan_toppra), ("reduced", reduced_peak_toppra)):
            try:
                baseline[key] = fn(robot, limits, W)
            except ToppraError as e:
                baseline[key] = str(e)
            except ImportError as e:
                baseline[key] = f"{e} (pip install toppra)"
            except Exception as e:  # reported, never a traceback from a thread
                baseline[key] = f"{type(e).__name__}: {e}"
        return baseline

    payload = None
    if args.payload is not None:
        with resources.as_file(data / DEMO_PAYLOAD) as p:
            payload, carrying = _load_payload(args.payload or str(p), robot, len(W) - 1)
        _check_waypoints(carrying, limits, W, args.waypoints or DEMO_WAYPOINTS)

    toppra_result = _in_thread(run_toppra)
    peak_result = _in_thread(tg.plan, robot, limits.peak_only(keep_structure=True), W, K, warm_start=args.warm_start)
    loaded_result = (_in_thread(tg.plan, robot, limits, W, K, warm_start=args.warm_start, payload=payload)
                     if payload is not None else None)
    full, t_full = _timed(tg.plan, robot, limits, W, K, warm_start=args.warm_start)
    peak, t_peak = peak_result()
    baseline, t_toppra = toppra_result()
    if full.trajectory is None or peak.trajectory is None:
        raise InputError(f"infeasible: {full.reason or peak.reason}")

    rows = [evaluate(robot, limits, "TOTG-C", full.trajectory, W, certificate=full.certificate),
            evaluate(robot, limits, "TOTG-C peak only", peak.trajectory, W)]
    notes = [f"TOTG-C: {full.status}" + (f" ({full.reason})" if full.reason else "")
             + f"; TOTG-C peak only: {peak.status} for the peak limits (judged here against all limits)",
             "TOPP-RA: spline through the waypoints, velocity + acceleration + torque peaks; measured on its motion "
             "converted to constant-acceleration knots (totgc_jax/baselines/toppra.py)"]
    toppra_files = {}
    for key, label, fname in (("full", "TOPP-RA", "toppra.npz"), ("reduced", None, "toppra_reduced.npz")):
        r = baseline[key]
        if isinstance(r, str):
            notes.append(f"{'TOPP-RA' if key == 'full' else 'TOPP-RA with reduced peaks'} failed: {r}")
            continue
        if key == "reduced":
            label = f"TOPP-RA x{r.scale:.2f} peaks"
            notes.append(f"{label}: bisection on the peak scale ({r.solves} TOPP-RA runs) until every RMS ratio "
                         f"<= 1.001 (the paper used a fixed 70%)")
        rows.append(evaluate(robot, limits, label, r.trajectory, W, certificate=r.certificate))
        toppra_files[fname] = r.trajectory
    joint = most_loaded_joint(rows)
    text = tables(rows, limits, robot, joint)
    loaded = None
    if loaded_result is not None:
        loaded, _ = loaded_result()
        if loaded.trajectory is None:
            raise InputError(f"infeasible with the payload: {loaded.reason}")
        others = [("TOTG-C planned empty", full.trajectory)]
        if not isinstance(baseline["full"], str):
            others.append(("TOPP-RA planned empty", baseline["full"].trajectory))
        text += "\n\n" + payload_table(robot, limits, W, payload, others + [("TOTG-C planned carrying", loaded.trajectory)])
    print()
    print(text)
    print()
    print("\n".join(notes))

    from .plots import comparison_figure

    fig = comparison_figure(robot, limits, rows, joint,
                            title=f"{robot.name} {'package sorting' if not args.waypoints else Path(args.waypoints).name}"
                                  f", joint {robot.joint_names[joint]}: TOTG-C vs TOPP-RA under peak and RMS limits")
    _check_samples(full.trajectory.T, args.rate, str(out / "totgc.json"))
    out.mkdir(parents=True, exist_ok=True)
    files = {"totgc.npz": full.trajectory, "totgc_peak_only.npz": peak.trajectory, **toppra_files}
    if loaded is not None:
        files["totgc_payload.npz"] = loaded.trajectory
    for name, traj in files.items():
        traj.save(out / name)
    full.trajectory.save(out / "totgc.json", robot=robot, rate_hz=args.rate)
    fig.savefig(out / "comparison.png", dpi=110)
    (out / "tables.txt").write_text(text + "\n\n" + "\n".join(notes) + "\n")
    import jax

    total = time.perf_counter() - _START
    print(f"\nwrote {out}/: {', '.join(files)}, totgc.json (ROS JointTrajectory at {args.rate:g} Hz), "
          f"comparison.png, tables.txt")
    print(f"{total:.1f} s in all; compilation (tracing, XLA or loading from the cache "
          f"{jax.config.jax_compilation_cache_dir}) {timer.seconds:.1f} s summed over the threads; the two TOTG-C "
          f"plans side by side {t_full:.1f} s and {t_peak:.1f} s (both include the one compilation of the solver, "
          f"or its load from the cache), "
          f"TOPP-RA {t_toppra:.1f} s beside them")
    return EXIT_OK


# ----------------------------------------------------------------------------- parser


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="totgc", description="Time-optimal trajectories under peak and RMS limits.")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    def common(sp, waypoints=True):
        sp.add_argument("--robot", default="ur5", help="built-in name (ur5, ur10, panda, xarm7) or URDF path")
        sp.add_argument("--limits", help="limits JSON file (format: docs/limits.md); default: Limits.default(robot)")
        if waypoints:
            sp.add_argument("--waypoints", required=True, help="waypoints .csv or .npy, shape (N+1, n)")

    def payload(sp):
        sp.add_argument("--payload", metavar="FILE",
                        help="payload JSON: mass, com, inertia, frame and the segments that carry it (docs/files.md)")

    def intervals(sp, default=10):
        sp.add_argument("--intervals-per-segment", type=_intervals, default=default,
                        help=f"intervals per segment (default {default}, at most {MAX_INTERVALS_PER_SEGMENT})")

    sp = sub.add_parser("plan", help="plan one path")
    common(sp)
    intervals(sp)
    payload(sp)
    sp.add_argument("--out", required=True, help="trajectory file (.npz, .csv or .json)")
    sp.add_argument("--format", choices=FORMATS,
                    help="npz: the exact knots; csv: t, q, qd, qdd, tau rows at --rate; json: ROS "
                         "trajectory_msgs/JointTrajectory at --rate (default: from the --out suffix, else npz; formats: docs/files.md)")
    sp.add_argument("--rate", type=_rate, default=100.0,
                    help=f"sampling rate of csv and json, Hz (default 100, at most {MAX_RATE_HZ:g})")
    sp.add_argument("--plot", help="also write a figure of the trajectory (PNG, PDF or SVG)")
    sp.set_defaults(func=cmd_plan)

    sp = sub.add_parser("batch", help="plan a batch of paths")
    common(sp, waypoints=False)
    intervals(sp)
    payload(sp)
    sp.add_argument("--paths", required=True, help=".npy of shape (B, N+1, n)")
    sp.add_argument("--out", required=True, help="batch .npz")
    sp.add_argument("--chunk-size", type=_positive_int,
                    help="paths per tg.plan call (default 64; with --processes 1); the progress bar advances per chunk")
    sp.add_argument("--quiet", action="store_true", help="no progress bar (it is off anyway when stderr is no terminal)")
    sp.add_argument("--plot", help="also write histograms of T and of the worst constraint ratio")
    sp.add_argument("--ray", nargs="?", const="", metavar="ADDRESS",
                    help="plan on a Ray cluster, one task per chunk (pip install 'totgc_jax[ray]'): ADDRESS of its "
                         "head (HOST:6379, ray://HOST:10001 or auto); without ADDRESS, RAY_ADDRESS or a new local "
                         "cluster. Same npz as without --ray; a chunk whose worker dies is rerun (README: Ray)")
    sp.add_argument("--ray-cpus-per-task", type=_positive, default=1.0, metavar="CPUS",
                    help="CPUs Ray reserves for each chunk task (default 1)")
    sp.add_argument("--processes", type=_positive_int, metavar="N",
                    help="plan in N worker processes on this machine, each pinned to its own CPU core (a 2-core CPU "
                         "plans 2.1-2.3x as many paths per second with 2 as in this process); same npz")
    sp.set_defaults(func=cmd_batch)

    sp = sub.add_parser("check", help="certify a trajectory")
    common(sp)
    sp.add_argument("trajectory", help="trajectory file (.npz, .csv or .json written by totgc plan)")
    sp.add_argument("--payload", metavar="FILE",
                    help="payload JSON to check the motion with (docs/files.md); default: the payload the "
                         "trajectory file records, if any")
    sp.add_argument("--plot", help="also write a figure of the trajectory, the worst joint highlighted")
    sp.set_defaults(func=cmd_check)

    sp = sub.add_parser("demo", help="TOTG-C vs TOPP-RA on the built-in package-sorting path")
    sp.add_argument("--out", default="totgc_out", help="output folder (default totgc_out)")
    intervals(sp, DEMO_INTERVALS)
    sp.add_argument("--robot", default="ur5", help=argparse.SUPPRESS)
    sp.add_argument("--limits", help="limits JSON instead of the built-in demo limits")
    sp.add_argument("--waypoints", help="waypoints instead of the built-in package-sorting path")
    sp.add_argument("--rate", type=_rate, default=100.0,
                    help=f"sampling rate of totgc.json, Hz (default 100, at most {MAX_RATE_HZ:g})")
    sp.add_argument("--payload", nargs="?", const="", metavar="FILE",
                    help="also plan the path carrying a payload and print Table III: the plans made empty, "
                         "executed carrying it, against the plan made with it. Without FILE the built-in "
                         f"{DEMO_PAYLOAD}: a 3 kg package from the pick (waypoint 1) to the place (waypoint 3)")
    sp.add_argument("--warm-start", action=argparse.BooleanOptionalAction, default=DEMO_WARM_START,
                    help="start TOTG-C from the solution of the peak-only problem (tg.plan's default). "
                         "Off by default in the demo: it compiles faster without")
    sp.set_defaults(func=cmd_demo)
    return p


def main(argv=None) -> int:
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as e:  # --help (0) or a usage error (2, already reported on one line)
        return int(e.code or 0)
    try:
        enable_compilation_cache()
        return args.func(args)
    except (InputError, ValueError, OSError) as e:
        msg = " ".join(str(e).split()) or type(e).__name__
        print(f"totgc: error: {msg}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("totgc: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
