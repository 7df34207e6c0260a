"""TOTG-C in JAX against the CasADi + IPOPT reference of the same model, on random paths.

    python benchmarks/planner_vs_ipopt.py --robot ur5 --limit-set A --paths 100 --waypoints 10 \
        --intervals 10 --ipopt-paths 20

Limit sets (peaks from the URDF):
  A: acceleration 10 rad/s^2; velocity RMS whole 60% / 2 s 85%; torque RMS whole 60% / 2 s 80% of peak.
  B: acceleration 25 rad/s^2; velocity RMS loose (whole 95% / 2 s 98%); torque RMS whole 12% / 2 s 20% of
     peak, raised per joint to 1.1x the largest gravity torque over the sampled waypoints so every path
     can rest at its ends.
Writes benchmarks/results/planner_vs_ipopt_<robot>_<set>.{md,json}: certified count, statuses, what
binds, the T gap to IPOPT, and wall times (JAX batched per path amortised, compile separately; IPOPT
sequential, per path) measured in this one process.
"""
from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

import totgc_jax as tg
from totgc_jax.baselines.ipopt import solve_ipopt


def limit_set(robot, name: str, W) -> tg.Limits:
    if name == "A":
        return tg.Limits.default(robot, acceleration=10.0)
    G = np.abs(np.asarray(robot.gravity(W.reshape(-1, robot.n)))).max(axis=0)
    peak = robot.effort_limit
    lim = tg.Limits.default(robot, acceleration=25.0, velocity_rms={"whole": 0.95, "2.0": 0.98},
                            torque_rms={"whole": 0.12, "2.0": 0.2})
    rms = {k: np.minimum(np.maximum(v, 1.1 * G), peak) for k, v in lim.torque_rms.items()}
    import dataclasses

    return dataclasses.replace(lim, torque_rms=rms)


def random_paths(robot, count: int, waypoints: int, seed: int) -> np.ndarray:
    """Waypoints uniform in the joint range, clipped to [-pi, pi] (the paper's Fig. 5 spans the workspace)."""
    rng = np.random.default_rng(seed)
    lo = np.maximum(robot.position_lower, -np.pi)
    hi = np.minimum(robot.position_upper, np.pi)
    return rng.uniform(lo, hi, size=(count, waypoints, robot.n))


def binding(cert) -> str:
    """Kind of the constraint closest to its limit (e.g. 'torque rms 2.0s')."""
    return max(cert.ratios, key=lambda k: cert.ratios[k].max())


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robot", default="ur5")
    ap.add_argument("--limit-set", default="A", choices=["A", "B"])
    ap.add_argument("--paths", type=int, default=100)
    ap.add_argument("--waypoints", type=int, default=10)
    ap.add_argument("--intervals", type=int, default=10)
    ap.add_argument("--ipopt-paths", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)

    robot = tg.load_robot(args.robot)
    P = random_paths(robot, args.paths, args.waypoints, args.seed)
    limits = limit_set(robot, args.limit_set, P)

    # compile on a batch of the same shape (the jit cache keys on shapes), then time the real batch
    t0 = time.perf_counter()
    tg.plan(robot, limits, P, args.intervals)
    first = time.perf_counter() - t0
    t0 = time.perf_counter()
    res = tg.plan(robot, limits, P, args.intervals)
    batch_time = time.perf_counter() - t0
    compile_time = first - batch_time

    ipopt = []
    for i in range(min(args.ipopt_paths, args.paths)):
        r = solve_ipopt(robot, limits, P[i], args.intervals)
        ipopt.append(dict(T=r.T, success=r.success, wall_time=r.wall_time, iterations=r.iterations))
        print(f"path {i}: JAX T={res[i].T:.4f} {res[i].status}, IPOPT T={r.T:.4f} {r.ipopt_status} "
              f"{r.wall_time:.1f}s", flush=True)

    statuses = {s: res.status.count(s) for s in set(res.status)}
    binds = {}
    for p in res.paths:
        if p.certificate is not None:
            k = binding(p.certificate)
            binds[k] = binds.get(k, 0) + 1
    gaps = np.array([(res[i].T - r["T"]) / r["T"] for i, r in enumerate(ipopt) if r["success"] and res[i].certified])
    ipopt_time = float(np.median([r["wall_time"] for r in ipopt])) if ipopt else float("nan")
    out = dict(
        command="python " + " ".join([sys.argv[0]] + (argv if argv is not None else sys.argv[1:])),
        date=datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        machine=dict(cores=os.cpu_count(), cpu=platform.processor() or platform.machine(),
                     load_average=os.getloadavg()),
        robot=args.robot, limit_set=args.limit_set, paths=args.paths, waypoints=args.waypoints,
        intervals_per_segment=args.intervals, statuses=statuses, binding=binds,
        repaired=int(sum(p.time_scale > 1 for p in res.paths)),
        gap_to_ipopt=dict(n=int(len(gaps)), mean=float(gaps.mean()) if len(gaps) else None,
                          max_abs=float(np.abs(gaps).max()) if len(gaps) else None),
        jax=dict(batch_wall_s=batch_time, per_path_s=batch_time / args.paths, compile_s=compile_time),
        ipopt=dict(paths=len(ipopt), median_wall_s=ipopt_time, runs=ipopt),
        speedup_per_path=ipopt_time / (batch_time / args.paths),
    )
    stem = Path(__file__).parent / "results" / f"planner_vs_ipopt_{args.robot}_{args.limit_set}"
    stem.parent.mkdir(exist_ok=True)
    stem.with_suffix(".json").write_text(json.dumps(out, indent=1))
    md = [f"# TOTG-C (JAX) vs CasADi + IPOPT: {args.robot}, limit set {args.limit_set}", "",
          f"- command: `{out['command']}`", f"- date: {out['date']}",
          f"- machine: {out['machine']['cores']} cores, {out['machine']['cpu']}, load average at end "
          f"{', '.join(f'{x:.1f}' for x in out['machine']['load_average'])}",
          f"- {args.paths} random paths, {args.waypoints} waypoints, {args.intervals} intervals per segment", "",
          "| figure | value |", "|---|---|",
          f"| statuses | {statuses} |", f"| repaired by a uniform slow-down | {out['repaired']} |",
          f"| binding constraint (count of paths) | {binds} |",
          f"| T gap to IPOPT (mean, max abs; n) | {out['gap_to_ipopt']['mean']}, {out['gap_to_ipopt']['max_abs']}; "
          f"{out['gap_to_ipopt']['n']} |",
          f"| JAX batched, per path (s) | {batch_time / args.paths:.3f} |",
          f"| JAX compile (s) | {compile_time:.1f} |",
          f"| IPOPT sequential, median per path (s) | {ipopt_time:.3f} |",
          f"| IPOPT / JAX per-path time | {out['speedup_per_path']:.2f}x |"]
    stem.with_suffix(".md").write_text("\n".join(md) + "\n")
    print("\n".join(md))


if __name__ == "__main__":
    main()
