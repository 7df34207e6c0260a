"""Profile of the CasADi + IPOPT reference (totgc_jax/baselines/ipopt.py), path by path.

    python benchmarks/ipopt_profile.py --limit-set B --waypoints 10 --intervals 10 --paths 0
    python benchmarks/ipopt_profile.py --limit-set A --waypoints 5 --intervals 5 --paths 0 1 2

Paths and limit sets as in benchmarks/planner_vs_ipopt.py (same seed, same paths). Every IPOPT
solve runs at print level 5 with its timing statistics; the log of path i goes to
benchmarks/results/raw/ipopt_profile_<stem>_p<i>.log and its figures (problem sizes, iterations,
CPU and wall seconds in IPOPT, in the Jacobian, in the Hessian, in the linear solver; per solve:
the peak-only warm starts, then each round of the full problem) to
benchmarks/results/ipopt_profile_<stem>.{json,md}, with the command, the load average and versions.
"""
from __future__ import annotations

import argparse
import contextlib
import ctypes
import datetime
import json
import os
import re
import sys
import time
from pathlib import Path

import totgc_jax as tg
from totgc_jax.baselines.ipopt import WINDOW_BAND, solve_ipopt

sys.path.insert(0, str(Path(__file__).parent))
from planner_vs_ipopt import RESULTS, limit_set, machine, random_paths, versions  # noqa: E402

_COUNT = re.compile(r"^(Total number of [a-z ]+|Number of nonzeros in [A-Za-z ]+?)\.*:\s+(\d+)", re.M)
_TIMING = re.compile(r"^\s*([A-Za-z ]+?)\.{2,}:\s+([\d.]+) \(sys:\s+[\d.]+ wall:\s+([\d.]+)\)", re.M)
_TIMED = ("OverallAlgorithm", "Function Evaluations", "Equality constraint Jacobian",
          "Inequality constraint Jacobian", "Lagrangian Hessian", "PDSystemSolverTotal")


@contextlib.contextmanager
def stdout_to(path: Path):
    """Send the process's stdout (IPOPT prints from C) to ``path``."""
    libc = ctypes.CDLL(None)
    sys.stdout.flush()
    saved = os.dup(1)
    with open(path, "w") as f:
        os.dup2(f.fileno(), 1)
        try:
            yield
        finally:
            libc.fflush(None)
            sys.stdout.flush()
            os.dup2(saved, 1)
            os.close(saved)


def parse(log: str) -> list:
    """Per IPOPT solve in the log: sizes, iterations, exit, (CPU s, wall s) of the timed parts."""
    solves = []
    for part in log.split("This is Ipopt")[1:]:
        s = {k.strip(): int(v) for k, v in _COUNT.findall(part)}
        it = re.search(r"Number of Iterations\.+:\s+(\d+)", part)
        s["iterations"] = int(it.group(1)) if it else None
        ex = re.search(r"EXIT: (.*)", part)
        s["exit"] = ex.group(1).strip() if ex else None
        s.update({k: (float(c), float(w)) for k, c, w in _TIMING.findall(part) if k in _TIMED})
        solves.append(s)
    return solves


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robot", default="ur5")
    ap.add_argument("--limit-set", default="B", choices=["A", "B"])
    ap.add_argument("--waypoints", type=int, default=10)
    ap.add_argument("--intervals", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--pool", type=int, default=20, help="size of the seeded path set the paths are taken from")
    ap.add_argument("--paths", type=int, nargs="+", default=[0])
    ap.add_argument("--window-band", type=int, default=WINDOW_BAND)
    args = ap.parse_args(argv)
    robot = tg.load_robot(args.robot)
    limits = limit_set(robot, args.limit_set)
    P = random_paths(robot, limits, args.limit_set, args.pool, args.waypoints, args.seed)
    stem = f"{args.robot}_{args.limit_set}_{args.waypoints}x{args.intervals}_s{args.seed}_band{args.window_band}"
    (RESULTS / "raw").mkdir(parents=True, exist_ok=True)
    command = "python benchmarks/ipopt_profile.py " + " ".join(sys.argv[1:] if argv is None else argv)
    out = dict(command=command, date=datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
               versions=versions(), machine_before=machine(), paths={})
    for i in args.paths:
        log = RESULTS / "raw" / f"ipopt_profile_{stem}_p{i}.log"
        t0 = time.process_time()
        with stdout_to(log):
            r = solve_ipopt(robot, limits, P[i], args.intervals, window_band=args.window_band, print_level=5,
                            ipopt_options={"print_timing_statistics": "yes"})
        out["paths"][str(i)] = dict(T=r.T, success=r.success, status=r.ipopt_status, wall_s=r.wall_time,
                                    cpu_s=time.process_time() - t0, build_s=r.build_time,
                                    warm_start_s=r.warm_start_time, warm_start_iterations=r.warm_start_iterations,
                                    iterations=r.iterations, rounds=r.rounds, load_after=os.getloadavg(),
                                    solves=parse(log.read_text()))
        print(f"path {i}: T={r.T:.6f} {r.ipopt_status} wall {r.wall_time:.1f}s rounds {r.rounds}", flush=True)
    out["machine_after"] = machine()
    (RESULTS / f"ipopt_profile_{stem}.json").write_text(json.dumps(out, indent=1))

    def cw(s, key):
        return "/".join(f"{x:.1f}" for x in s[key]) if key in s else "n/a"

    md = [f"# IPOPT reference profile: {args.robot}, limit set {args.limit_set}, {args.waypoints} waypoints x "
          f"{args.intervals} intervals, window band {args.window_band}", "",
          f"- command: `{command}`", f"- date: {out['date']}",
          f"- machine: {out['machine_before']['cores']} cores, {out['machine_before']['cpu']}; load average before "
          f"{', '.join(f'{x:.1f}' for x in out['machine_before']['load_average'])}, after "
          f"{', '.join(f'{x:.1f}' for x in out['machine_after']['load_average'])}",
          f"- versions: {out['versions']}", "",
          "| path | T (s) | status | wall (s) | CPU (s) | build (s) | warm start (s, iterations) | rounds | iterations |",
          "|---|---|---|---|---|---|---|---|---|"]
    for i, p in out["paths"].items():
        md.append(f"| {i} | {p['T']:.6f} | {p['status']} | {p['wall_s']:.1f} | {p['cpu_s']:.1f} | {p['build_s']:.1f} | "
                  f"{p['warm_start_s']:.1f}, {p['warm_start_iterations']} | {p['rounds']} | {p['iterations']} |")
    md += ["", "Per IPOPT solve, in order: the peak-only warm starts (coarse grid, then the full grid where RMS limits "
           "need it), then each round of the full problem; seconds as CPU/wall:", "",
           "| path | solve | variables | eq / ineq constraints | Jacobian nnz (eq + ineq) | Hessian nnz | iterations | "
           "IPOPT total | function evaluations | constraint Jacobian | Hessian | linear solver |",
           "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for i, p in out["paths"].items():
        for k, s in enumerate(p["solves"]):
            jac = [s.get(f"{w} constraint Jacobian", (0.0, 0.0)) for w in ("Equality", "Inequality")]
            md.append(
                f"| {i} | {k} | {s.get('Total number of variables')} | {s.get('Total number of equality constraints')} / "
                f"{s.get('Total number of inequality constraints')} | "
                f"{s.get('Number of nonzeros in equality constraint Jacobian')} + "
                f"{s.get('Number of nonzeros in inequality constraint Jacobian')} | "
                f"{s.get('Number of nonzeros in Lagrangian Hessian')} | {s['iterations']} | {cw(s, 'OverallAlgorithm')} | "
                f"{cw(s, 'Function Evaluations')} | {jac[0][0] + jac[1][0]:.1f}/{jac[0][1] + jac[1][1]:.1f} | "
                f"{cw(s, 'Lagrangian Hessian')} | {cw(s, 'PDSystemSolverTotal')} |")
    (RESULTS / f"ipopt_profile_{stem}.md").write_text("\n".join(md) + "\n")
    print("\n".join(md))


if __name__ == "__main__":
    main()
