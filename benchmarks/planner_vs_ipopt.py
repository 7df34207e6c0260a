"""TOTG-C in JAX against the CasADi + IPOPT reference of the same model, on random paths.

    python benchmarks/planner_vs_ipopt.py jax    --robot ur5 --limit-set A --paths 100
    python benchmarks/planner_vs_ipopt.py ipopt  --robot ur5 --limit-set A --paths 100 --first 0 --count 20
    python benchmarks/planner_vs_ipopt.py report --robot ur5 --limit-set A --paths 100

(``--waypoints 10 --intervals 10`` by default). The ``ipopt`` part may be split over
processes (``--first/--count``); each part writes its raw results under
benchmarks/results/raw/ and ``report`` merges them into
benchmarks/results/planner_vs_ipopt_<robot>_<set>[_<paths> unless 100].{md,json}. An IPOPT process paused mid-solve
(to leave the CPU to another run) has its pause recorded in benchmarks/results/raw/ipopt_paused.json
({stem: {path: seconds}}); ``report`` subtracts it from that path's wall time and lists it.

Limit sets (peaks from the URDF):
  A: acceleration 10 rad/s^2; velocity RMS whole 60% / 2 s 85%; torque RMS whole 60% / 2 s 80% of peak.
  B: acceleration 25 rad/s^2; velocity RMS loose (whole 95% / 2 s 98%); torque RMS whole 15% / 2 s 20%
     of peak. Waypoints are resampled until the gravity torque of every joint is at most 80% of the
     whole-RMS limit, so every path can rest at its ends and hold its waypoints.
Paths: waypoints uniform in the joint range clipped to [-pi, pi] (seeded).

The jax part times, in one process: the compile of the B-path batch and of a single path
(ahead-of-time, reported separately), a first single-path call (cache load and the compile of the
float64 rebuild and certifier, reported), ``--single`` paths planned one per call, then one
``tg.plan`` call on the whole batch (its compiled program loaded from the persistent cache).
"""
from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

import totgc_jax as tg

RESULTS = Path(__file__).parent / "results"


def limit_set(robot, name: str) -> tg.Limits:
    if name == "A":
        return tg.Limits.default(robot, acceleration=10.0)
    return tg.Limits.default(robot, acceleration=25.0, velocity_rms={"whole": 0.95, "2.0": 0.98},
                             torque_rms={"whole": 0.15, "2.0": 0.2})


def random_paths(robot, limits, name: str, count: int, waypoints: int, seed: int) -> np.ndarray:
    """(count, waypoints, n) uniform in the joint range clipped to [-pi, pi]; set B: low-gravity waypoints.

    Drawn in blocks of 20 paths (block 0 from ``seed``, block k from the seed sequence (seed, k)), so
    that the first paths of a larger set are the paths of a smaller one: IPOPT results on the first
    20 serve every set size.
    """
    blocks = [_random_block(robot, limits, name, BLOCK, waypoints, np.random.default_rng(seed if k == 0 else [seed, k]))
              for k in range(-(-count // BLOCK))]  # whole blocks (set B's redraws depend on the block's size)
    return np.concatenate(blocks)[:count]


BLOCK = 20


def _random_block(robot, limits, name, count, waypoints, rng):
    import jax

    lo = np.maximum(robot.position_lower, -np.pi)
    hi = np.minimum(robot.position_upper, np.pi)
    P = rng.uniform(lo, hi, size=(count, waypoints, robot.n))
    if name == "B":
        cap = 0.8 * np.asarray(limits.torque_rms["whole"])
        with jax.enable_x64(True):
            for _ in range(1000):
                bad = np.any(np.abs(np.asarray(robot.gravity(P))) > cap, axis=-1)
                if not bad.any():
                    break
                P[bad] = rng.uniform(lo, hi, size=(int(bad.sum()), robot.n))
    return P


def ipopt_runs(stem: str) -> dict:
    """IPOPT runs of benchmarks/results/raw/ipopt_<stem>_*.json merged: {path index (str): run}."""
    runs = {}
    for f in sorted((RESULTS / "raw").glob(f"ipopt_{stem}_*.json")):
        runs.update(json.loads(f.read_text())["runs"])
    return runs


def write_results(name: str, out: dict, md: list) -> None:
    """Write benchmarks/results/<name>.json (``out``) and .md (the lines ``md``), and print the markdown."""
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / f"{name}.json").write_text(json.dumps(out, indent=1))
    (RESULTS / f"{name}.md").write_text("\n".join(md) + "\n")
    print("\n".join(md))


def binding(cert) -> str:
    """Kind of the constraint closest to its limit (e.g. 'torque rms 2.0s')."""
    return max(cert.ratios, key=lambda k: cert.ratios[k].max())


def machine() -> dict:
    cpu = platform.processor() or platform.machine()
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return dict(cores=os.cpu_count(), cpu=cpu, load_average=os.getloadavg())


def source_commit() -> str:
    """The git commit of the imported totgc_jax sources, '+modified' if the package or the benchmark
    scripts differ from it (results files are not counted), or 'unknown' outside a git checkout."""
    root = Path(tg.__file__).resolve().parents[1]
    git = lambda *a: subprocess.run(["git", "-C", str(root), *a], capture_output=True, text=True, timeout=30)
    try:
        commit = git("rev-parse", "--short", "HEAD").stdout.strip()
        changed = git("status", "--porcelain", "--untracked-files=no", "--", "totgc_jax", "benchmarks/*.py").stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return (commit + ("+modified" if changed else "")) if commit else "unknown"


def versions() -> dict:
    import casadi
    import jax

    return dict(totgc_jax=tg.__version__ if hasattr(tg, "__version__") else "dev", commit=source_commit(),
                jax=jax.__version__, casadi=casadi.__version__, numpy=np.__version__,
                python=platform.python_version())


def stem(args, count: bool = True) -> str:
    """Raw-file stem; without the path count for IPOPT parts (path i is the same in every set size)."""
    size = f"{args.paths}x" if count else ""
    return f"{args.robot}_{args.limit_set}_{size}{args.waypoints}x{args.intervals}_s{args.seed}"


def part_jax(args, robot, limits, P):
    import jax
    import jax.numpy as jnp

    from totgc_jax import cache, planner
    from totgc_jax.problem.grid import Grid
    from totgc_jax.solver.alm import ALMOptions

    jax.config.update("jax_compilation_cache_dir", tempfile.mkdtemp(prefix="totgc_bench_cache_"))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    grid = Grid.make(args.intervals, args.waypoints - 1)
    compile_s = {}
    with jax.enable_x64(True):
        for B in (args.paths, 1):
            t0 = time.perf_counter()
            # the program tg.plan calls: traced, exported and compiled into the cache (totgc_jax/cache.py)
            call, leaves = cache.exported_program(*planner._exported_solver(grid, ALMOptions(), True), robot, limits,
                                                  jnp.asarray(P[:B]), jnp.ones(B, bool))
            call.lower(*leaves).compile()
            compile_s[B] = time.perf_counter() - t0
    print(f"compile: batch {compile_s[args.paths]:.1f}s, single {compile_s[1]:.1f}s", flush=True)
    # one path first: loads the solve from the cache and compiles the float64 rebuild and certifier
    t0 = time.perf_counter()
    tg.plan(robot, limits, P[0], args.intervals)
    warmup_s = time.perf_counter() - t0
    single = []
    for i in range(min(args.single, args.paths)):
        t0 = time.perf_counter()
        r1 = tg.plan(robot, limits, P[i], args.intervals)
        single.append(dict(wall_s=time.perf_counter() - t0, T=r1.T, status=r1.status))
    t0 = time.perf_counter()
    res = tg.plan(robot, limits, P, args.intervals)
    batch_s = time.perf_counter() - t0
    print(f"batch of {args.paths}: {batch_s:.1f}s, {res.status.count('certified')} certified", flush=True)
    paths = []
    for p in res.paths:
        paths.append(dict(T=p.T, status=p.status, reason=p.reason, time_scale=p.time_scale,
                          converged=p.converged, outer=p.outer_iterations, inner=p.inner_iterations,
                          warm_start_inner=p.warm_start_iterations,
                          binding=binding(p.certificate) if p.certificate is not None else None,
                          worst_ratio=p.certificate.worst_ratio if p.certificate is not None else None,
                          ratios={k: float(np.max(v)) for k, v in p.certificate.ratios.items()}
                          if p.certificate is not None else {}))
    return dict(compile_batch_s=compile_s[args.paths], compile_single_s=compile_s[1], batch_wall_s=batch_s,
                first_call_s=warmup_s,
                single=single, paths=paths, machine=machine())


def part_ipopt(args, robot, limits, P):
    from totgc_jax.baselines.ipopt import solve_ipopt

    runs = {}
    for i in range(args.first, min(args.first + args.count, args.paths)):
        r = solve_ipopt(robot, limits, P[i], args.intervals)
        cert = tg.certify(robot, limits, P[i], r.trajectory)
        runs[str(i)] = dict(T=r.T, success=bool(r.success), status=r.ipopt_status, wall_s=r.wall_time,
                            iterations=r.iterations, certified=bool(cert.certified), worst_ratio=cert.worst_ratio,
                            durations=r.durations.tolist(), qdd=r.qdd.tolist())
        print(f"path {i}: IPOPT T={r.T:.4f} {r.ipopt_status} {r.wall_time:.1f}s", flush=True)
    return dict(runs=runs, machine=machine())


def report(args):
    raw = RESULTS / "raw"
    jx = json.loads((raw / f"jax_{stem(args)}.json").read_text())
    ipopt = {i: r for i, r in ipopt_runs(stem(args, count=False)).items() if int(i) < args.paths}
    paused_file = raw / "ipopt_paused.json"
    paused = json.loads(paused_file.read_text()).get(stem(args, count=False), {}) if paused_file.exists() else {}
    for i, seconds in paused.items():  # a process paused mid-solve: its wall time less the pause
        if i in ipopt:
            ipopt[i] = {**ipopt[i], "wall_s": ipopt[i]["wall_s"] - seconds, "paused_s": seconds}
    paths = jx["paths"]
    statuses, binds, active = {}, {}, {}
    for p in paths:
        statuses[p["status"]] = statuses.get(p["status"], 0) + 1
        if p["binding"]:
            binds[p["binding"]] = binds.get(p["binding"], 0) + 1
        for k, r in p.get("ratios", {}).items():
            if r >= 0.999:
                active[k] = active.get(k, 0) + 1
    inner = np.array([p["inner"] + p.get("warm_start_inner", 0) for p in paths])
    gaps = np.array([(paths[int(i)]["T"] - r["T"]) / r["T"] for i, r in ipopt.items()
                     if r["success"] and paths[int(i)]["status"] == "certified"])
    ipopt_s = np.array([r["wall_s"] for r in ipopt.values()])
    per_path_batch = jx["batch_wall_s"] / len(paths)
    single_s = np.array([s["wall_s"] for s in jx["single"]])
    out = dict(command=f"python benchmarks/planner_vs_ipopt.py {{jax,ipopt,report}} --robot {args.robot} "
                       f"--limit-set {args.limit_set} --paths {args.paths} --waypoints {args.waypoints} "
                       f"--intervals {args.intervals} --seed {args.seed}",
               date=datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
               versions=versions(), jax_machine=jx["machine"],
               statuses=statuses, binding=binds, active=active, repaired=int(sum(p["time_scale"] > 1 for p in paths)),
               gap_to_ipopt=dict(n=int(len(gaps)), mean=float(gaps.mean()) if len(gaps) else None,
                                 max_abs=float(np.abs(gaps).max()) if len(gaps) else None,
                                 all=gaps.tolist()),
               jax=dict(batch_wall_s=jx["batch_wall_s"], per_path_batched_s=per_path_batch,
                        single_median_s=float(np.median(single_s)) if len(single_s) else None,
                        single_n=int(len(single_s)),
                        compile_batch_s=jx["compile_batch_s"], compile_single_s=jx["compile_single_s"]),
               ipopt=dict(paths=len(ipopt), median_wall_s=float(np.median(ipopt_s)) if len(ipopt_s) else None,
                          min_wall_s=float(ipopt_s.min()) if len(ipopt_s) else None,
                          max_wall_s=float(ipopt_s.max()) if len(ipopt_s) else None),
               paths=paths, ipopt_runs=ipopt)
    med = out["ipopt"]["median_wall_s"]
    out["ratio_batched"] = med / per_path_batch if med else None
    out["ratio_single"] = med / out["jax"]["single_median_s"] if med and len(single_s) else None
    name = f"planner_vs_ipopt_{args.robot}_{args.limit_set}" + ("" if args.paths == 100 else f"_{args.paths}")
    (RESULTS / f"{name}.json").write_text(json.dumps(out, indent=1))
    g = out["gap_to_ipopt"]
    fmt = lambda x: "n/a" if x is None else f"{x:.3g}"
    md = [f"# TOTG-C (JAX) vs CasADi + IPOPT: {args.robot}, limit set {args.limit_set}", "",
          f"- command: `{out['command']}`", f"- date: {out['date']}",
          f"- machine: {jx['machine']['cores']} cores, {jx['machine']['cpu']}; load average after the JAX part "
          f"{', '.join(f'{x:.1f}' for x in jx['machine']['load_average'])}",
          f"- versions: {out['versions']}",
          "- solver: ALMOptions(), warm_start=True",
          f"- {args.paths} random paths, {args.waypoints} waypoints, {args.intervals} intervals per segment "
          f"(limit sets: see the script's docstring)", "",
          "| figure | value |", "|---|---|",
          f"| statuses | {statuses} |", f"| repaired by a uniform slow-down (<= 5%) | {out['repaired']} |",
          f"| highest-ratio constraint (count of paths; several are at 1.000 at once) | {binds} |",
          f"| limit kinds active, ratio >= 0.999 (count of paths) | {active or 'not recorded'} |",
          f"| T gap to IPOPT: mean, max abs (n paths) | {100 * g['mean']:.3f}%, {100 * g['max_abs']:.3f}% ({g['n']}) |"
          if g["n"] else "| T gap to IPOPT | no IPOPT result |",
          f"| inner iterations per path, warm-start stages included: median, max | {int(np.median(inner))}, "
          f"{int(np.max(inner))} |",
          f"| JAX: one plan() call on {args.paths} paths, wall (s) | {jx['batch_wall_s']:.1f} |",
          f"| JAX batched, per path (s) | {per_path_batch:.3f} |",
          f"| JAX one path per call, median (s; n) | {fmt(out['jax']['single_median_s'])} ({len(single_s)}) |",
          f"| JAX compile, batch / single (s) | {jx['compile_batch_s']:.1f} / {jx['compile_single_s']:.1f} |",
          f"| JAX first single-path call: cache load + certifier compile (s) | {jx['first_call_s']:.1f} |",
          f"| IPOPT, one path, median [min, max] (s; n) | {fmt(med)} [{fmt(out['ipopt']['min_wall_s'])}, "
          f"{fmt(out['ipopt']['max_wall_s'])}] ({len(ipopt)}) |",
          f"| IPOPT paths paused mid-solve (pause subtracted from their wall time, raw/ipopt_paused.json) | "
          f"{ {i: r['paused_s'] for i, r in ipopt.items() if 'paused_s' in r} or 'none'} |",
          f"| IPOPT trajectories certified by our certifier (of those checked) | "
          f"{sum(bool(r['certified']) for r in ipopt.values() if 'certified' in r)} / "
          f"{sum('certified' in r for r in ipopt.values())} |",
          f"| IPOPT / JAX per path: batched, single | {fmt(out['ratio_batched'])}x, {fmt(out['ratio_single'])}x |"]
    (RESULTS / f"{name}.md").write_text("\n".join(md) + "\n")
    print("\n".join(md))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("part", choices=["jax", "ipopt", "report"])
    ap.add_argument("--robot", default="ur5")
    ap.add_argument("--limit-set", default="A", choices=["A", "B"])
    ap.add_argument("--paths", type=int, default=100)
    ap.add_argument("--waypoints", type=int, default=10)
    ap.add_argument("--intervals", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--single", type=int, default=5, help="paths also planned one per call (jax part)")
    ap.add_argument("--first", type=int, default=0, help="first path index (ipopt part)")
    ap.add_argument("--count", type=int, default=20, help="number of paths (ipopt part)")
    args = ap.parse_args(argv)
    if args.part == "report":
        return report(args)
    robot = tg.load_robot(args.robot)
    limits = limit_set(robot, args.limit_set)
    P = random_paths(robot, limits, args.limit_set, args.paths, args.waypoints, args.seed)
    (RESULTS / "raw").mkdir(parents=True, exist_ok=True)
    if args.part == "jax":
        out, name = part_jax(args, robot, limits, P), f"jax_{stem(args)}.json"
    else:
        out, name = part_ipopt(args, robot, limits, P), f"ipopt_{stem(args, count=False)}_{args.first:04d}.json"
    (RESULTS / "raw" / name).write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
