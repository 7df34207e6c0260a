"""One process against worker processes pinned to one core each, on the same batch, in one run.

    python benchmarks/processes.py --limit-set A --paths 20

ur5, random paths of benchmarks/planner_vs_ipopt.py (10 waypoints x 10 intervals by default).
Both programs (the batch's, for ``tg.plan`` in this process, and a single path's, which the
workers of ``tg.plan_processes`` run) are compiled first into a fresh compilation cache, so the
timed calls load them. Then, alternating (``--rounds``): ``tg.plan`` on the whole batch in this
process, and ``tg.plan_processes`` with ``--processes`` workers (their start and program load
included). The paths' T and statuses must agree. IPOPT's per-path time: the stored
``planner_vs_ipopt.py ipopt`` runs of the same paths, when there are any.
Writes benchmarks/results/processes_<robot>_<set>_<paths>.{md,json}.
"""
from __future__ import annotations

import argparse
import datetime
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from planner_vs_ipopt import ipopt_runs, limit_set, machine, random_paths, source_commit, write_results  # noqa: E402

import totgc_jax as tg  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robot", default="ur5")
    ap.add_argument("--limit-set", default="A", choices=["A", "B"])
    ap.add_argument("--paths", type=int, default=20)
    ap.add_argument("--waypoints", type=int, default=10)
    ap.add_argument("--intervals", type=int, default=10)
    ap.add_argument("--processes", type=int, default=len(os.sched_getaffinity(0)))
    ap.add_argument("--rounds", type=int, default=1, help="timed calls of each kind, alternating")
    args = ap.parse_args(argv)
    load_start = os.getloadavg()
    robot = tg.load_robot(args.robot)
    limits = limit_set(robot, args.limit_set)
    P = random_paths(robot, limits, args.limit_set, args.paths, args.waypoints, 0)
    os.environ["TOTGC_CACHE_DIR"] = tempfile.mkdtemp(prefix="totgc_processes_cache_")  # the workers' too
    tg.enable_compilation_cache()
    t0 = time.perf_counter()
    tg.plan(robot, limits, P[0], args.intervals)  # the single-path program (the workers load it)
    tg.plan(robot, limits, P[:2], args.intervals, chunk_size=2)  # the float64 rebuild and certifier
    compile_single_s = time.perf_counter() - t0
    from totgc_jax import cache, planner
    from totgc_jax.problem.grid import Grid
    from totgc_jax.solver.alm import ALMOptions
    import jax
    import jax.numpy as jnp

    with jax.enable_x64(True):  # the batch's program, ahead of time
        t0 = time.perf_counter()
        call, leaves = cache.exported_program(*planner._exported_solver(Grid.make(args.intervals, args.waypoints - 1),
                                                                        ALMOptions(), True), robot, limits,
                                              jnp.asarray(P), jnp.ones(len(P), bool))
        call.lower(*leaves).compile()
        compile_batch_s = time.perf_counter() - t0
    print(f"compile: single {compile_single_s:.1f}s, batch {compile_batch_s:.1f}s", flush=True)
    runs = {"one process": [], f"{args.processes} processes": []}
    results = {}
    for r in range(args.rounds):
        for kind in (list(runs) if r % 2 == 0 else list(runs)[::-1]):
            t0 = time.perf_counter()
            if kind == "one process":
                res = tg.plan(robot, limits, P, args.intervals)
            else:
                res = tg.plan_processes(robot, limits, P, args.intervals, processes=args.processes)
            runs[kind].append(time.perf_counter() - t0)
            results[kind] = res
            print(f"{kind}: {runs[kind][-1]:.1f}s, {res.status.count('certified')} certified", flush=True)
    one, many = results.values()
    assert one.status == many.status, (one.status, many.status)
    dT = float(np.nanmax(np.abs(np.asarray(one.T) - np.asarray(many.T)) / np.asarray(one.T)))
    stem = f"{args.robot}_{args.limit_set}_{args.waypoints}x{args.intervals}_s0"
    ipopt = [r["wall_s"] for i, r in ipopt_runs(stem).items() if int(i) < args.paths and r.get("wall_s")]
    ipopt_s = float(np.median(ipopt)) if ipopt else None
    per_path = {k: float(np.median(v)) / args.paths for k, v in runs.items()}
    out = dict(command=f"python benchmarks/processes.py --robot {args.robot} --limit-set {args.limit_set} "
                       f"--paths {args.paths} --waypoints {args.waypoints} --intervals {args.intervals} "
                       f"--processes {args.processes} --rounds {args.rounds}",
               date=datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
               commit=source_commit(), machine=machine(), load_average_start=load_start,
               compile_single_s=compile_single_s, compile_batch_s=compile_batch_s, wall_s=runs,
               per_path_s=per_path, certified=one.status.count("certified"), max_relative_T_difference=dT,
               ipopt_median_s=ipopt_s, ipopt_paths=len(ipopt))
    fmt = lambda x: f"{x:.1f}" if x is not None else "-"
    md = [f"# One process against {args.processes} pinned worker processes: {args.robot}, set {args.limit_set}, "
          f"{args.paths} paths of {args.waypoints} waypoints x {args.intervals} intervals", "",
          f"- command: `{out['command']}`", f"- date: {out['date']}; commit {out['commit']}",
          f"- machine: {out['machine']['cores']} cores, {out['machine']['cpu']}; load average at the start "
          f"{', '.join(f'{x:.2f}' for x in load_start)}, at the end {', '.join(f'{x:.2f}' for x in os.getloadavg())}",
          f"- compile (not in the times below): single path {compile_single_s:.1f} s, batch {compile_batch_s:.1f} s", "",
          "| run | wall (s) per call | s per path | paths per second | IPOPT's per-path time over it |", "|---|---|---:|---:|---:|"]
    for k, v in runs.items():
        md.append(f"| {k} | {', '.join(f'{x:.1f}' for x in v)} | {per_path[k]:.2f} | {1 / per_path[k]:.2f} | "
                  f"{fmt(ipopt_s / per_path[k] if ipopt_s else None)}{'x' if ipopt_s else ''} |")
    md += ["", f"{out['certified']}/{args.paths} certified both ways, the same statuses; T apart by at most "
               f"{dT:.1e} (relative). {args.processes} processes over one: "
               f"{per_path['one process'] / per_path[f'{args.processes} processes']:.2f}x the paths per second. "
               f"IPOPT: median of {len(ipopt)} stored runs of these paths ({fmt(ipopt_s)} s)" if ipopt else
               "IPOPT: no stored runs of these paths."]
    write_results(f"processes_{args.robot}_{args.limit_set}_{args.paths}", out, md)


if __name__ == "__main__":
    main()
