"""Ray fan-out (totgc_jax/distributed.py): 1 worker against 2, and the overhead of Ray against a local batch.

    nice -n 15 python benchmarks/ray_fanout.py --paths 16 --waypoints 3 --intervals 4 --chunk-size 4

ur5, limit set A of benchmarks/planner_vs_ipopt.py, random paths (seeded). In one process, with a
fresh persistent compilation cache (TOTGC_CACHE_DIR, inherited by the Ray workers):
  local: ``tg.plan_chunks`` over the batch in chunks of ``--chunk-size`` (the loop of ``totgc batch``),
         once cold (compiles the solver, fills the cache) then ``--repeats`` times warm;
  ray W: a fresh local cluster ``ray.init(num_cpus=W)`` (W = 1, 2), ``tg.plan_ray`` with 1 CPU per task,
         once cold (workers start, import JAX, load the solver from the cache) then ``--repeats`` times
         warm (the same workers, the solver compiled in them).
Certified paths/s are over the warm runs (median wall time); Ray's overhead is its warm time with 1
worker minus the local warm time (same cores, one path after the other in both). Every run's T must
equal the local T to 1e-9 (checked). Writes benchmarks/results/<name>.{md,json} (``--name``, default
ray_fanout).
"""
from __future__ import annotations

import argparse
import datetime
import os
import resource
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--paths", type=int, default=16)
    ap.add_argument("--waypoints", type=int, default=3)
    ap.add_argument("--intervals", type=int, default=4)
    ap.add_argument("--chunk-size", type=int, default=4)
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--name", default="ray_fanout")
    args = ap.parse_args(argv)
    os.environ["TOTGC_CACHE_DIR"] = tempfile.mkdtemp(prefix="totgc_ray_bench_")  # before ray.init: workers inherit it

    import ray

    import totgc_jax as tg
    from planner_vs_ipopt import limit_set, machine, random_paths, versions, write_results
    from totgc_jax.cli import enable_compilation_cache

    enable_compilation_cache()
    robot = tg.load_robot("ur5")
    limits = limit_set(robot, "A")
    P = random_paths(robot, limits, "A", args.paths, args.waypoints, args.seed)
    load = {"start": os.getloadavg()}
    cache = Path(os.environ["TOTGC_CACHE_DIR"])
    entries = lambda: len(list(cache.iterdir()))  # a worker that compiled instead of loading adds entries

    def local():
        out = []
        for _, chunk in tg.plan_chunks(robot, limits, P, args.intervals, chunk_size=args.chunk_size):
            out.extend(chunk.paths)
        return tg.PlanResult(tuple(out))

    def timed(fn):
        t0 = time.perf_counter()
        r = fn()
        return r, time.perf_counter() - t0

    ref, cold = timed(local)
    warm = [timed(local)[1] for _ in range(args.repeats)]
    runs = [dict(mode="local", workers=0, cold_s=cold, warm_s=warm, cache_entries_after=entries(),
                 max_rss_mb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)]

    @ray.remote(num_cpus=1)
    def max_rss_mb():
        import resource

        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024

    print(f"local: cold {cold:.2f} s, warm {warm}", flush=True)
    for W in args.workers:
        t0 = time.perf_counter()
        ray.init(num_cpus=W, include_dashboard=False, log_to_driver=False)
        init_s = time.perf_counter() - t0
        go = lambda: tg.plan_ray(robot, limits, P, args.intervals, chunk_size=args.chunk_size)
        try:
            res, cold = timed(go)
            warm, same = [], [res]
            for _ in range(args.repeats):
                r, s = timed(go)
                warm.append(s)
                same.append(r)
            rss = max(ray.get([max_rss_mb.remote() for _ in range(2 * W)]))  # lands on the (idle) planning workers
        finally:
            ray.shutdown()
        for r in same:
            assert r.status == ref.status and np.allclose(r.T, ref.T, rtol=1e-9, equal_nan=True), (r.T, ref.T)
        runs.append(dict(mode="ray", workers=W, init_s=init_s, cold_s=cold, warm_s=warm, cache_entries_after=entries(),
                         worker_max_rss_mb=rss))
        print(f"ray {W} worker(s): init {init_s:.2f} s, cold {cold:.2f} s, warm {warm}", flush=True)
    load["end"] = os.getloadavg()
    certified = ref.status.count("certified")
    for r in runs:
        r["warm_median_s"] = statistics.median(r["warm_s"])
        r["certified_per_s"] = certified / r["warm_median_s"]
    local_s = runs[0]["warm_median_s"]
    one = next((r for r in runs if r["workers"] == 1), None)
    overhead = None if one is None else one["warm_median_s"] - local_s
    out = dict(command="python benchmarks/ray_fanout.py " + " ".join(argv if argv is not None else sys.argv[1:]),
               date=datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
               machine=machine(), load_average=load, versions=dict(versions(), ray=ray.__version__),
               robot="ur5", limit_set="A", paths=args.paths, waypoints=args.waypoints, intervals=args.intervals,
               chunk_size=args.chunk_size, certified=certified, T=ref.T.tolist(), status=ref.status, runs=runs,
               ray_overhead_s=overhead)
    f = lambda x: ", ".join(f"{v:.2f}" for v in x)
    md = [f"# Ray fan-out: ur5 set A, {args.paths} paths of {args.waypoints} waypoints x {args.intervals} intervals, "
          f"chunks of {args.chunk_size}", "",
          f"- command: `{out['command']}`", f"- date: {out['date']}",
          f"- machine: {out['machine']['cores']} cores, {out['machine']['cpu']}; load average at start "
          f"{f(load['start'])}, at end {f(load['end'])} (a shared machine: the timings are noisy)",
          f"- versions: {out['versions']}",
          f"- {certified}/{args.paths} certified; every Ray run gave the local statuses and T (to 1e-9)", "",
          "| run | ray.init (s) | cold (s) | warm runs (s) | warm median (s) | certified paths/s | cache entries after "
          "| max RSS (MB) |", "|---|---:|---:|---|---:|---:|---:|---:|"]
    for r in runs:
        label = "local (plan_chunks, 1 process)" if r["mode"] == "local" else f"Ray, {r['workers']} worker(s)"
        init = f"{r['init_s']:.2f}" if "init_s" in r else "-"
        md.append(f"| {label} | {init} | {r['cold_s']:.2f} | {f(r['warm_s'])} | {r['warm_median_s']:.2f} | "
                  f"{r['certified_per_s']:.2f} | {r['cache_entries_after']} | {r.get('max_rss_mb', r.get('worker_max_rss_mb')):.0f} |")
    md += ["", "cold: the first run (local: compiles the solver; Ray: starts the workers, which load it from the "
               "persistent cache); warm: the same process / workers again. Cache entries: files in the fresh persistent "
               "cache after the run (more after a Ray run: its workers compiled programs the cache did not hold). Max RSS: the driver process for local, the largest worker "
               "for Ray (asked by a probe task after the runs)."]
    if overhead is not None:
        md.append(f"Ray's overhead (1 worker warm - local warm): {overhead:.2f} s per batch of {args.paths} paths "
                  f"({overhead / max(len(range(0, args.paths, args.chunk_size)), 1):.2f} s per chunk task).")
    write_results(args.name, out, md)


if __name__ == "__main__":
    main()
