"""The inner steps of the augmented-Lagrangian solver side by side, on the same paths, one path per
call, in one process: L-BFGS (the default, with its peak-only warm-start stages), Newton with the
structured merit Hessian from rest, and Newton with its peak-only stage (``warm_start=True``).

    python benchmarks/inner_solver.py --robot ur5 --limit-set B --waypoints 6 --intervals 10 --paths 3

Writes benchmarks/results/inner_solver_<robot>_<set>_<W>x<K>.{md,json}: per path and solver the
compile time (the first path's), the solve time, T, status, outer iterations and inner iterations
of the full problem (L-BFGS: function evaluations; Newton: Newton steps, each one Hessian), with
those of the warm-start stages in brackets.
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

SOLVERS = {"lbfgs": dict(inner="lbfgs", warm_start=True), "newton": dict(inner="newton", warm_start=False),
           "newton_staged": dict(inner="newton", warm_start=True)}


def run(args):
    import jax
    import jax.numpy as jnp

    from totgc_jax import planner
    from totgc_jax.problem.grid import Grid
    from totgc_jax.solver.alm import ALMOptions

    robot = tg.load_robot(args.robot)
    limits = limit_set(robot, args.limit_set)
    P = random_paths(robot, limits, args.limit_set, args.paths, args.waypoints, args.seed)
    grid = Grid.make(args.intervals, args.waypoints - 1)
    out = dict(command=" ".join(sys.argv), versions=versions(), machine=machine(), runs={})
    for name in args.solvers:
        spec = SOLVERS[name]
        opts = ALMOptions(inner=spec["inner"])
        runs = []
        with jax.enable_x64(True):
            t0 = time.perf_counter()
            solve = planner._solve_batch.lower(robot, limits, jnp.asarray(P[:1]), grid, opts, spec["warm_start"]).compile()
            compile_s = time.perf_counter() - t0
        for i in range(args.paths):
            with jax.enable_x64(True):
                t0 = time.perf_counter()
                sol = jax.block_until_ready(solve(robot, limits, jnp.asarray(P[i:i + 1])))
                wall = time.perf_counter() - t0
            r = planner._path_results(robot, limits, grid, sol, P[i:i + 1])[0]
            runs.append(dict(path=i, solve_s=wall, T=r.T, status=r.status, outer=int(sol.outer_iterations[0]),
                             inner=int(sol.inner_iterations[0]),
                             warm_start_iterations=np.asarray(sol.warm_start_iterations[0]).tolist()))
            print(f"{name} path {i}: {wall:.2f} s T={r.T:.6f} {r.status} outer={runs[-1]['outer']} "
                  f"inner={runs[-1]['inner']}", flush=True)
        out["runs"][name] = dict(compile_s=compile_s, paths=runs)
    out["machine_after"] = machine()
    md = [f"# Inner solvers: {args.robot}, limit set {args.limit_set}, {args.waypoints} waypoints x {args.intervals} "
          f"intervals, {args.paths} paths", "",
          f"`{out['command']}` at commit {out['versions'].get('commit')}; load average before "
          f"{out['machine']['load_average']}, after {out['machine_after']['load_average']}. One path per call, "
          "solve time after the compile. Inner = L-BFGS evaluations or Newton steps of the full problem "
          "(the warm-start stages' in brackets: coarse + full grid).", "",
          "| path | solver | solve [s] | T [s] | status | outer | inner |", "|---|---|---|---|---|---|---|"]
    for i in range(args.paths):
        for name in args.solvers:
            r = out["runs"][name]["paths"][i]
            warm = f" ({'+'.join(map(str, r['warm_start_iterations']))})" if SOLVERS[name]["warm_start"] else ""
            md.append(f"| {i} | {name} | {r['solve_s']:.2f} | {r['T']:.6f} | {r['status']} | {r['outer']} | "
                      f"{r['inner']}{warm} |")
    md += ["", "Compile: " + ", ".join(f"{k} {v['compile_s']:.1f} s" for k, v in out["runs"].items())]
    write_results(f"inner_solver_{args.robot}_{args.limit_set}_{args.waypoints}x{args.intervals}", out, md)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robot", default="ur5")
    ap.add_argument("--limit-set", default="B", choices=["A", "B"])
    ap.add_argument("--waypoints", type=int, default=6)
    ap.add_argument("--intervals", type=int, default=10)
    ap.add_argument("--paths", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--solvers", nargs="+", default=list(SOLVERS), choices=list(SOLVERS))
    run(ap.parse_args(argv))


if __name__ == "__main__":
    main()
