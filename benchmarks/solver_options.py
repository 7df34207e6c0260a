"""Solver options against each other: T, status and inner iterations of ``tg.plan`` on the same paths.

    python benchmarks/solver_options.py --paths 0 1 2 3 4 5 --options '{"objective_rtol": 1e-6}' '{}'

ur5, limit set ``--limit-set`` (default B) and the seeded paths of benchmarks/planner_vs_ipopt.py,
``--waypoints`` waypoints (default 10), 10 intervals per segment, one path per ``tg.plan`` call (float64 solve, float64
certificate). Each ``--options`` entry is a JSON object of ``ALMOptions`` fields ('{}': the
defaults), and optionally "warm_start" (``tg.plan``'s: true or false); the first is the
reference of the comparison. T is also compared with IPOPT's where benchmarks/results/raw holds an
IPOPT run of the path (10 waypoints). Writes
benchmarks/results/<--name>.{json,md} (default solver_options).
"""
from __future__ import annotations

import argparse
import datetime
import json
import sys
import time
from pathlib import Path


import totgc_jax as tg
from totgc_jax.solver.alm import ALMOptions

sys.path.insert(0, str(Path(__file__).parent))
from planner_vs_ipopt import ipopt_runs, limit_set, machine, random_paths, source_commit, write_results  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--paths", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--options", nargs="+", default=["{}"], help="JSON objects of ALMOptions fields")
    ap.add_argument("--limit-set", choices=("A", "B"), default="B")
    ap.add_argument("--waypoints", type=int, default=10)
    ap.add_argument("--name", default="solver_options")
    args = ap.parse_args(argv)
    robot = tg.load_robot("ur5")
    limits = limit_set(robot, args.limit_set)
    P = random_paths(robot, limits, args.limit_set, max(args.paths) + 1, args.waypoints, 0)
    ipopt = {int(i): r["T"] for i, r in ipopt_runs(f"ur5_{args.limit_set}_10x10_s0").items()
             if r["success"]} if args.waypoints == 10 else {}
    out = dict(command="python benchmarks/solver_options.py " + " ".join(sys.argv[1:] if argv is None else argv),
               date=datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
               commit=source_commit(), machine=machine(), runs=[], first_call_s={})
    for text in args.options:
        fields = json.loads(text)
        warm_start = fields.pop("warm_start", True)  # plan()'s warm_start: true or false
        options = ALMOptions(**fields)
        t0 = time.perf_counter()
        tg.plan(robot, limits, P[args.paths[0]], 10, options=options, warm_start=warm_start)  # compile, not in the runs
        out["first_call_s"][text] = time.perf_counter() - t0
        for i in args.paths:
            t0 = time.perf_counter()
            r = tg.plan(robot, limits, P[i], 10, options=options, warm_start=warm_start)
            out["runs"].append(dict(options=text, path=i, wall_s=time.perf_counter() - t0, T=r.T, status=r.status,
                                    converged=r.converged, worst_ratio=r.certificate.worst_ratio,
                                    outer=r.outer_iterations, inner=r.inner_iterations,
                                    warm_start_inner=r.warm_start_iterations,
                                    gap_to_ipopt=(r.T / ipopt[i] - 1) if i in ipopt else None))
            print(out["runs"][-1], flush=True)
    out["machine_after"] = machine()
    ref = {r["path"]: r for r in out["runs"] if r["options"] == args.options[0]}
    gap = lambda r: "n/a" if r["gap_to_ipopt"] is None else f"{100 * r['gap_to_ipopt']:+.3f}%"
    md = [f"# Solver options on ur5 set-{args.limit_set} paths ({args.waypoints} waypoints, 10 intervals per segment)", "",
          f"- command: `{out['command']}`", f"- commit: {out['commit']}", f"- date: {out['date']}",
          f"- machine: {out['machine']['cores']} cores, load average before "
          f"{', '.join(f'{x:.1f}' for x in out['machine']['load_average'])}, after "
          f"{', '.join(f'{x:.1f}' for x in out['machine_after']['load_average'])}",
          f"- reference: options {args.options[0]}", "",
          "| options | path | T (s) | T vs reference | T vs IPOPT | status | converged | worst ratio | outer | inner (warm start) "
          "| wall (s) |",
          "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in out["runs"]:
        dT = 100 * (r["T"] - ref[r["path"]]["T"]) / ref[r["path"]]["T"]
        md.append(f"| `{r['options']}` | {r['path']} | {r['T']:.6f} | {dT:+.4f}% | {gap(r)} | {r['status']} | {r['converged']} | "
                  f"{r['worst_ratio']:.6f} | {r['outer']} | {r['inner']} ({r['warm_start_inner']}) | {r['wall_s']:.1f} |")
    md.append("")
    for text in args.options:
        runs = [r for r in out["runs"] if r["options"] == text]
        md.append(f"- `{text}`: inner iterations {sum(r['inner'] for r in runs)} in all "
                  f"(+{sum(r['warm_start_inner'] for r in runs)} in warm-start stages), "
                  f"wall {sum(r['wall_s'] for r in runs):.0f} s (first call, compile included, "
                  f"{out['first_call_s'][text]:.1f} s), certified {sum(r['status'] == 'certified' for r in runs)}"
                  f"/{len(runs)}, converged {sum(r['converged'] for r in runs)}/{len(runs)}, "
                  f"max |T change| {max(abs(r['T'] / ref[r['path']]['T'] - 1) for r in runs) * 100:.4f}%"
                  + "".join(f", T vs IPOPT mean {100 * sum(g) / len(g):+.3f}% max {100 * max(g):+.3f}% ({len(g)} paths)"
                            for g in [[r["gap_to_ipopt"] for r in runs if r["gap_to_ipopt"] is not None]] if g))
    write_results(args.name, out, md)


if __name__ == "__main__":
    main()
