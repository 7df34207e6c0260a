"""Which limits bind on the paths of a limit set: the full plan's active limits and what the peak-only plan violates.

    python benchmarks/what_binds.py --limit-set B --paths 20

ur5 (``--robot``), the seeded paths of benchmarks/planner_vs_ipopt.py, 10 waypoints, 10 intervals
per segment. Per path: TOTG-C with every limit (T) and with the peak limits only (T peak-only),
both certified in float64 against every limit. A limit kind is *active* in the full plan where
its largest certified ratio is at least 0.999 (several are active at once: the optimum is
pinned by all of them); a continuous limit *binds* where the peak-only plan exceeds it (then the
full plan must be slower to meet it). Writes benchmarks/results/what_binds_<robot>_<set>.{md,json}.
"""
from __future__ import annotations

import argparse
import datetime
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from planner_vs_ipopt import limit_set, machine, random_paths, write_results  # noqa: E402

ACTIVE = 0.999


def main(argv=None):
    import totgc_jax as tg

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robot", default="ur5")
    ap.add_argument("--limit-set", default="B", choices=["A", "B"])
    ap.add_argument("--paths", type=int, default=20)
    args = ap.parse_args(argv)
    robot = tg.load_robot(args.robot)
    limits = limit_set(robot, args.limit_set)
    P = random_paths(robot, limits, args.limit_set, args.paths, 10, 0)
    t0 = time.perf_counter()
    full = tg.plan(robot, limits, P, 10)
    peak = tg.plan(robot, limits.peak_only(), P, 10)
    wall = time.perf_counter() - t0
    rows = []
    for i, (f, p) in enumerate(zip(full.paths, peak.paths)):
        active = sorted(k for k, r in f.certificate.ratios.items() if np.max(r) >= ACTIVE) if f.certificate else []
        cert = tg.certify(robot, limits, P[i], p.trajectory) if p.trajectory is not None else None
        violated = sorted(k for k, r in cert.ratios.items() if np.max(r) > 1 + 1e-3) if cert else []
        rows.append(dict(path=i, T=f.T, T_peak_only=p.T, status=f.status, active=active,
                         peak_only_violates=violated))
        print(rows[-1], flush=True)
    count = lambda key: {k: sum(k in r[key] for r in rows) for k in sorted({k for r in rows for k in r[key]})}
    ratio = np.array([r["T"] / r["T_peak_only"] for r in rows])
    out = dict(command="python benchmarks/what_binds.py " + " ".join(sys.argv[1:] if argv is None else argv),
               date=datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
               machine=machine(), wall_s=wall, paths=rows, active=count("active"),
               peak_only_violates=count("peak_only_violates"),
               continuous_binds=int(sum(any("rms" in k for k in r["peak_only_violates"]) for r in rows)),
               T_over_peak_only=dict(median=float(np.median(ratio)), min=float(ratio.min()), max=float(ratio.max())))
    md = [f"# What binds: {args.robot}, limit set {args.limit_set}, {args.paths} paths", "",
          f"- command: `{out['command']}`", f"- date: {out['date']}",
          f"- machine: {out['machine']['cores']} cores, load average {', '.join(f'{x:.1f}' for x in out['machine']['load_average'])}",
          f"- wall: {wall:.0f} s for both plans of every path", "",
          "| figure | value |", "|---|---|",
          f"| full plan: statuses | { {s: full.status.count(s) for s in set(full.status)} } |",
          f"| full plan: paths on which each limit kind is active (ratio >= {ACTIVE}) | {out['active']} |",
          f"| peak-only plan: paths on which it exceeds each limit kind | {out['peak_only_violates']} |",
          f"| paths on which a continuous limit binds (the peak-only plan exceeds one) | {out['continuous_binds']} / {len(rows)} |",
          f"| T / T peak-only: median [min, max] | {np.median(ratio):.4f} [{ratio.min():.4f}, {ratio.max():.4f}] |"]
    name = f"what_binds_{args.robot}_{args.limit_set}"
    write_results(name, out, md)


if __name__ == "__main__":
    main()
