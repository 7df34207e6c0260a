"""The Newton step of the augmented-Lagrangian solver from rest and with its peak-only stage
(``warm_start=True``, the default) side by side, on the same paths, in one process.

    python benchmarks/inner_solver.py --robot ur5 --limit-set B --waypoints 6 --intervals 10 --paths 3
    python benchmarks/inner_solver.py --limit-set A --waypoints 3 --intervals 2 --paths 2000 --batch 500

Each call solves ``--batch`` paths (one compiled program per solver, compiled first); the solvers
alternate call by call, their order reversed every other call, so that the machine's drift falls on
all of them alike. Writes benchmarks/results/inner_solver_<robot>_<set>_<W>x<K>[_b<batch>].{md,json}:
per call and solver the solve time (after the compile), T, status, outer iterations and Newton
steps of the full problem, with those of the peak-only stage in brackets; with ``--batch`` > 1, their sums over the
call's paths and the steps' median and maximum.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from planner_vs_ipopt import limit_set, machine, random_paths, versions, write_results  # noqa: E402

import totgc_jax as tg  # noqa: E402

SOLVERS = {"newton": False, "newton_staged": True}  # name: warm_start


def run(args):
    import jax
    import jax.numpy as jnp

    from totgc_jax import planner
    from totgc_jax.problem.grid import Grid
    from totgc_jax.solver.alm import ALMOptions

    if args.paths % args.batch:
        raise SystemExit(f"--paths ({args.paths}) must be a multiple of --batch ({args.batch})")
    robot = tg.load_robot(args.robot)
    limits = limit_set(robot, args.limit_set)
    P = random_paths(robot, limits, args.limit_set, args.paths, args.waypoints, args.seed)
    grid = Grid.make(args.intervals, args.waypoints - 1)
    out = dict(command="python benchmarks/inner_solver.py " + " ".join(sys.argv[1:]), versions=versions(),
               machine=machine(), runs={name: dict(calls=[]) for name in args.solvers})
    solve = {}
    for name in args.solvers:
        with jax.enable_x64(True):
            t0 = time.perf_counter()
            solve[name] = planner._solve_batch.lower(robot, limits, jnp.asarray(P[:args.batch]), grid,
                                                     ALMOptions(), SOLVERS[name]).compile()
            out["runs"][name]["compile_s"] = time.perf_counter() - t0
    for c in range(args.paths // args.batch):
        Pc = P[c * args.batch:(c + 1) * args.batch]
        for name in (args.solvers if c % 2 == 0 else args.solvers[::-1]):
            with jax.enable_x64(True):
                t0 = time.perf_counter()
                sol = jax.block_until_ready(solve[name](robot, limits, jnp.asarray(Pc)))
                wall = time.perf_counter() - t0
            rs = planner._path_results(robot, limits, grid, sol, Pc)
            warm = int(np.sum(sol.warm_start_iterations))
            steps = np.asarray(sol.inner_iterations) + np.asarray(sol.warm_start_iterations)
            call = dict(call=c, solve_s=wall, T=float(np.sum([r.T for r in rs])), certified=sum(r.certified for r in rs),
                        status=rs[0].status, outer=int(np.sum(sol.outer_iterations)), inner=int(np.sum(sol.inner_iterations)),
                        warm_start_iterations=warm, steps_median=float(np.median(steps)), steps_max=int(steps.max()))
            out["runs"][name]["calls"].append(call)
            print(f"{name} call {c}: {wall:.2f} s T={call['T']:.6f} certified {call['certified']}/{len(Pc)} "
                  f"outer={call['outer']} inner={call['inner']}", flush=True)
    out["machine_after"] = machine()
    totals = {name: sum(c["solve_s"] for c in out["runs"][name]["calls"]) for name in args.solvers}
    out["solve_s_total"] = totals
    one = args.batch == 1
    md = [f"# Inner solvers: {args.robot}, limit set {args.limit_set}, {args.waypoints} waypoints x {args.intervals} "
          f"intervals, {args.paths} paths, {args.batch} per call", "",
          f"`{out['command']}` at commit {out['versions'].get('commit')}; load average before "
          f"{out['machine']['load_average']}, after {out['machine_after']['load_average']}. Solve time after the "
          "compile; the solvers alternate call by call. Inner = Newton steps of the full problem (the "
          "peak-only stage's in brackets)" + ("." if one else
          ", summed over the call's paths; steps = inner + warm start, per path."), "",
          "| path | solver | solve [s] | T [s] | status | outer | inner |" if one else
          "| call | solver | solve [s] | T summed [s] | certified | outer | inner | steps median / max |",
          "|---|---|---|---|---|---|---|" if one else "|---|---|---|---|---|---|---|---|"]
    for c in range(args.paths // args.batch):
        for name in args.solvers:
            r = out["runs"][name]["calls"][c]
            warm = f" ({r['warm_start_iterations']})" if SOLVERS[name] else ""
            md.append(f"| {c} | {name} | {r['solve_s']:.2f} | {r['T']:.6f} | " +
                      (f"{r['status']} | {r['outer']} | {r['inner']}{warm} |" if one else
                       f"{r['certified']}/{args.batch} | {r['outer']} | {r['inner']}{warm} | "
                       f"{r['steps_median']:.0f} / {r['steps_max']} |"))
    md += ["", "Compile: " + ", ".join(f"{k} {v['compile_s']:.1f} s" for k, v in out["runs"].items()),
           "Solve time in all: " + ", ".join(f"{k} {v:.1f} s" for k, v in totals.items())]
    suffix = "" if one else f"_b{args.batch}"
    write_results(f"inner_solver_{args.robot}_{args.limit_set}_{args.waypoints}x{args.intervals}{suffix}", out, md)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robot", default="ur5")
    ap.add_argument("--limit-set", default="B", choices=["A", "B"])
    ap.add_argument("--waypoints", type=int, default=6)
    ap.add_argument("--intervals", type=int, default=10)
    ap.add_argument("--paths", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--batch", type=int, default=1, help="paths per call")
    ap.add_argument("--solvers", nargs="+", default=list(SOLVERS), choices=list(SOLVERS))
    run(ap.parse_args(argv))


if __name__ == "__main__":
    main()
