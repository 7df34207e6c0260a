"""Streaming: a 10,000-path file planned in fixed-size chunks with bounded memory.

    python benchmarks/streaming.py --paths 10000 --chunk-size 500

ur5, limit set A, 3-waypoint paths, 2 intervals per segment (small paths: the point is the
memory and the single compile, not the solve). The paths are a memory-mapped .npy read chunk
by chunk by ``tg.plan_chunks``; after every chunk the resident memory (VmRSS) is recorded and
only T and the status are kept. Writes benchmarks/results/streaming.{md,json}.
"""
from __future__ import annotations

import argparse
import collections
import datetime
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from planner_vs_ipopt import limit_set, machine, random_paths, source_commit  # noqa: E402

RESULTS = Path(__file__).parent / "results"


def rss_mb() -> float:
    for line in open("/proc/self/status"):
        if line.startswith("VmRSS"):
            return int(line.split()[1]) / 1024
    return float("nan")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--paths", type=int, default=10000)
    ap.add_argument("--chunk-size", type=int, default=500)
    ap.add_argument("--waypoints", type=int, default=3)
    ap.add_argument("--intervals", type=int, default=2)
    args = ap.parse_args(argv)
    import totgc_jax as tg

    robot = tg.load_robot("ur5")
    limits = limit_set(robot, "A")
    file = Path(tempfile.mkdtemp()) / "paths.npy"
    np.save(file, random_paths(robot, limits, "A", args.paths, args.waypoints, 0))
    P = np.load(file, mmap_mode="r")
    T, status, trace = np.full(args.paths, np.nan), [], []
    load_at_start = os.getloadavg()
    start = time.perf_counter()
    for idx, chunk in tg.plan_chunks(robot, limits, P, args.intervals, chunk_size=args.chunk_size):
        T[idx] = chunk.T
        status.extend(chunk.status)
        trace.append(dict(done=int(idx[-1]) + 1, seconds=time.perf_counter() - start, rss_mb=rss_mb()))
        print(trace[-1], flush=True)
    rss = np.array([t["rss_mb"] for t in trace])
    out = dict(command="python benchmarks/streaming.py " + " ".join(argv if argv is not None else sys.argv[1:]),
               date=datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"), machine=machine(),
               load_average_at_start=load_at_start, commit=source_commit(),
               paths=args.paths, chunk_size=args.chunk_size, certified=status.count("certified"), statuses=dict(collections.Counter(status)),
               wall_s=trace[-1]["seconds"], trace=trace,
               rss_after_first_chunk_mb=float(rss[0]), rss_max_mb=float(rss.max()),
               rss_growth_after_second_chunk_mb=float(rss.max() - rss[min(1, len(rss) - 1)]))
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "streaming.json").write_text(json.dumps(out, indent=1))
    md = [f"# Streaming {args.paths} paths in chunks of {args.chunk_size}", "",
          f"- command: `{out['command']}`", f"- date: {out['date']}",
          f"- machine: {out['machine']['cores']} cores, {out['machine']['cpu']}; load average at the start "
          f"{', '.join(f'{x:.1f}' for x in load_at_start)}, at the end "
          f"{', '.join(f'{x:.1f}' for x in out['machine']['load_average'])}", f"- commit: {out['commit']}",
          f"- ur5, limit set A, {args.waypoints} waypoints, {args.intervals} intervals per segment; paths memory-mapped", "",
          "| figure | value |", "|---|---|",
          f"| certified | {out['certified']}/{args.paths} |",
          f"| statuses | {out['statuses']} |",
          f"| wall time (s), including the one compile | {out['wall_s']:.1f} |",
          f"| RSS after the first chunk (MB) | {out['rss_after_first_chunk_mb']:.0f} |",
          f"| RSS max over all chunks (MB) | {out['rss_max_mb']:.0f} |",
          f"| RSS growth after the second chunk (MB) | {out['rss_growth_after_second_chunk_mb']:.0f} |", "",
          "| paths done | s | RSS (MB) |", "|---:|---:|---:|"]
    md += [f"| {t['done']} | {t['seconds']:.1f} | {t['rss_mb']:.0f} |" for t in trace]
    (RESULTS / "streaming.md").write_text("\n".join(md) + "\n")
    print("\n".join(md[:12]))


if __name__ == "__main__":
    main()
