"""Throughput: certified paths per second against batch size, float64 and float32, with IPOPT as baseline.

    python benchmarks/throughput.py --batch-sizes 1 10 100 --dtypes float64 float32 --ipopt-paths 3

ur5, limit set A of benchmarks/planner_vs_ipopt.py, random paths (seeded) of ``--waypoints``
waypoints and ``--intervals`` intervals per segment. Every (batch size, dtype) runs in its own
subprocess, so its peak memory (max RSS) is its own; compile time is measured ahead of time and
reported apart from the solve (one ``tg.plan`` call, the compiled program loaded from a fresh
persistent cache). IPOPT solves ``--ipopt-paths`` of the same paths sequentially in this run. ``--host-devices 1 2``
repeats every case with the CPU split into that many XLA devices (tg.plan shards the paths over them):

    python benchmarks/throughput.py --waypoints 4 --intervals 5 --batch-sizes 20 --dtypes float64 \
        --host-devices 1 2 --ipopt-paths 3 --name throughput_devices
Writes benchmarks/results/<name>.{md,json} (``--name``, default throughput).
"""
from __future__ import annotations

import argparse
import datetime
import itertools
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

RESULTS = Path(__file__).parent / "results"
sys.path.insert(0, str(Path(__file__).parent))


def one_case(B: int, dtype: str, waypoints: int, intervals: int, seed: int, robot_name: str) -> dict:
    """Compile, then plan B paths in one call (run in a subprocess)."""
    import jax
    import jax.numpy as jnp

    import totgc_jax as tg
    from planner_vs_ipopt import limit_set, random_paths
    from totgc_jax import planner
    from totgc_jax.problem.grid import Grid
    from totgc_jax.solver.alm import ALMOptions

    jax.config.update("jax_compilation_cache_dir", tempfile.mkdtemp(prefix="totgc_tp_"))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    robot = tg.load_robot(robot_name)
    limits = limit_set(robot, "A")
    P = random_paths(robot, limits, "A", B, waypoints, seed)
    dt = jnp.float64 if dtype == "float64" else jnp.float32
    grid = Grid.make(intervals, waypoints - 1)
    devices = jax.local_devices()  # several with --host-devices: tg.plan shards the paths over them
    mesh = jax.sharding.Mesh(np.array(devices), ("paths",)) if len(devices) > 1 else None
    t0 = time.perf_counter()
    with jax.enable_x64(dt == jnp.float64):
        planner._solve_batch.lower(robot, limits, jnp.asarray(P, dt), grid, ALMOptions(), True, mesh).compile()
    compile_s = time.perf_counter() - t0
    tg.plan(robot, limits, P[:1], intervals, dtype=dt, chunk_size=1)  # warm-up: float64 rebuild compiled (one path solved), not timed
    t0 = time.perf_counter()
    res = tg.plan(robot, limits, P, intervals, dtype=dt)
    wall = time.perf_counter() - t0
    return dict(B=B, dtype=dtype, compile_s=compile_s, wall_s=wall, certified=res.status.count("certified"),
                T=res.T.tolist(), status=res.status, devices=[str(d) for d in jax.devices()],
                max_rss_mb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robot", default="ur5")
    ap.add_argument("--batch-sizes", type=int, nargs="+", default=[1, 10, 100])
    ap.add_argument("--dtypes", nargs="+", default=["float64", "float32"])
    ap.add_argument("--waypoints", type=int, default=10)
    ap.add_argument("--intervals", type=int, default=10)
    ap.add_argument("--ipopt-paths", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--host-devices", type=int, nargs="+", default=[1],
                    help="CPU devices to split the cores into (XLA_FLAGS=--xla_force_host_platform_device_count); "
                         "batch sizes must be multiples")
    ap.add_argument("--name", default="throughput")
    ap.add_argument("--budget", type=float, default=None,
                    help="seconds: skip the larger batch sizes once a case took more than a quarter of it")
    ap.add_argument("--case", help=argparse.SUPPRESS)  # internal: B,dtype for the subprocess
    args = ap.parse_args(argv)
    if args.case:
        B, dtype = args.case.split(",")
        print(json.dumps(one_case(int(B), dtype, args.waypoints, args.intervals, args.seed, args.robot)))
        return
    cases, start = [], time.perf_counter()
    for devices, dtype, B in itertools.product(args.host_devices, args.dtypes, args.batch_sizes):
        if args.budget and cases and (cases[-1]["compile_s"] + cases[-1]["wall_s"] > args.budget / 4
                                      or time.perf_counter() - start > args.budget):
            print(f"B={B} {dtype}: skipped (time budget)", flush=True)
            continue
        cmd = [sys.executable, __file__, "--case", f"{B},{dtype}", "--robot", args.robot,
               "--waypoints", str(args.waypoints), "--intervals", str(args.intervals), "--seed", str(args.seed)]
        env = dict(os.environ, XLA_FLAGS=f"{os.environ.get('XLA_FLAGS', '')} "
                   f"--xla_force_host_platform_device_count={devices}".strip())
        out = subprocess.run(cmd, capture_output=True, text=True, env=env)
        if out.returncode:
            print(out.stderr[-2000:], file=sys.stderr)
            raise SystemExit(f"case B={B} {dtype} failed")
        case = json.loads(out.stdout.strip().splitlines()[-1])
        case["certified_per_s"] = case["certified"] / case["wall_s"]
        cases.append(case)
        print(f"B={B:5d} {dtype} on {len(case['devices'])} device(s): compile {case['compile_s']:.1f}s, plan {case['wall_s']:.1f}s, "
              f"{case['certified']}/{B} certified, {case['certified_per_s']:.3f} certified paths/s, "
              f"max RSS {case['max_rss_mb']:.0f} MB", flush=True)
    from planner_vs_ipopt import limit_set, machine, random_paths, versions  # imports jax: only here, after the cases

    ipopt = []
    if args.ipopt_paths:
        import totgc_jax as tg
        from totgc_jax.baselines.ipopt import solve_ipopt

        robot = tg.load_robot(args.robot)
        limits = limit_set(robot, "A")
        P = random_paths(robot, limits, "A", max(args.ipopt_paths, 1), args.waypoints, args.seed)
        for i in range(args.ipopt_paths):
            r = solve_ipopt(robot, limits, P[i], args.intervals)
            ipopt.append(dict(T=r.T, success=bool(r.success), wall_s=r.wall_time))
            print(f"IPOPT path {i}: T={r.T:.4f} {r.ipopt_status} {r.wall_time:.1f}s", flush=True)
    ipopt_rate = (sum(r["success"] for r in ipopt) / sum(r["wall_s"] for r in ipopt)) if ipopt else None
    for c in cases:  # T gap on the paths IPOPT solved (the same seeded paths come first in every case)
        gaps = [(c["T"][i] - r["T"]) / r["T"] for i, r in enumerate(ipopt)
                if i < c["B"] and r["success"] and c["status"][i] == "certified"]
        c["gap_max_abs"] = float(np.max(np.abs(gaps))) if gaps else None
        c["ratio_to_ipopt"] = c["certified_per_s"] / ipopt_rate if ipopt_rate else None
    out = dict(command="python benchmarks/throughput.py " + " ".join(argv if argv is not None else sys.argv[1:]),
               date=datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
               machine=machine(), versions=versions(), robot=args.robot, waypoints=args.waypoints, intervals=args.intervals,
               cases=cases, ipopt=dict(runs=ipopt, certified_per_s=ipopt_rate))
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / f"{args.name}.json").write_text(json.dumps(out, indent=1))
    fmt = lambda x, f=".3g": "n/a" if x is None else format(x, f)
    md = [f"# Throughput: {args.robot}, {args.waypoints} waypoints, {args.intervals} intervals per segment", "",
          f"- command: `{out['command']}`", f"- date: {out['date']}",
          f"- machine: {out['machine']['cores']} cores, {out['machine']['cpu']}, load average at end "
          f"{', '.join(f'{x:.1f}' for x in out['machine']['load_average'])}",
          f"- versions: {out['versions']}",
          f"- IPOPT (sequential, same run): {len(ipopt)} paths, {fmt(ipopt_rate)} certified paths/s", "",
          "| devices | dtype | B | compile (s) | plan (s) | certified | certified paths/s | x IPOPT | max gap to IPOPT | max RSS (MB) |",
          "|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for c in cases:
        md.append(f"| {len(c['devices'])} | {c['dtype']} | {c['B']} | {c['compile_s']:.1f} | {c['wall_s']:.1f} | {c['certified']}/{c['B']} | "
                  f"{c['certified_per_s']:.3f} | {fmt(c['ratio_to_ipopt'])} | "
                  f"{fmt(None if c['gap_max_abs'] is None else 100 * c['gap_max_abs'])}% | {c['max_rss_mb']:.0f} |")
    (RESULTS / f"{args.name}.md").write_text("\n".join(md) + "\n")
    print("\n".join(md))


if __name__ == "__main__":
    main()
