"""The paper's Fig. 6: computation time against the number of waypoints and intervals per segment.

    python benchmarks/fig6_computation_time.py run --waypoints 2 4 6 8 10 --intervals 5 10 15 \
        --paths 20 --single 5 --ipopt-paths 3
    python benchmarks/fig6_computation_time.py report

ur5, limit set A of benchmarks/planner_vs_ipopt.py, random paths (seeded per cell). Per cell:
(a) TOTG-C JAX one path per call (median over ``--single`` paths), (b) the ``--paths`` paths in
one batched call (wall time / paths), (c) CasADi + IPOPT on ``--ipopt-paths`` of them; compile
times apart (ahead of time). Each cell is written to benchmarks/results/raw/fig6_<w>x<k>.json, with
the command that made it, as soon as it is done (each cell in its own process: one process that compiled
the solvers of five cells ran out of LLVM's section memory); a cell already there is skipped (``--force`` redoes
it), so a run can be resumed or split. ``report`` merges the cells into
benchmarks/results/fig6.{md,json,png}.
"""
from __future__ import annotations

import argparse
import datetime
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from planner_vs_ipopt import limit_set, machine, random_paths, source_commit, versions  # noqa: E402

RESULTS = Path(__file__).parent / "results"


def run_cell(robot, limits, w: int, k: int, paths: int, single: int, n_ipopt: int, seed: int) -> dict:
    import jax
    import jax.numpy as jnp

    import totgc_jax as tg
    from totgc_jax import cache, planner
    from totgc_jax.baselines.ipopt import solve_ipopt
    from totgc_jax.problem.grid import Grid
    from totgc_jax.solver.alm import ALMOptions

    P = random_paths(robot, limits, "A", paths, w, seed + 1000 * w + k)
    grid = Grid.make(k, w - 1)
    compile_s = {}
    with jax.enable_x64(True):
        for B in (paths, 1):
            t0 = time.perf_counter()
            # the program tg.plan calls: traced, exported and compiled into the cache (totgc_jax/cache.py)
            call, leaves = cache.exported_program(*planner._exported_solver(grid, ALMOptions(), True), robot, limits,
                                                  jnp.asarray(P[:B]), jnp.ones(B, bool))
            call.lower(*leaves).compile()
            compile_s[B] = time.perf_counter() - t0
    tg.plan(robot, limits, P[0], k)  # cache load + certifier compile, not timed
    single_s = []
    for i in range(min(single, paths)):
        t0 = time.perf_counter()
        tg.plan(robot, limits, P[i], k)
        single_s.append(time.perf_counter() - t0)
    t0 = time.perf_counter()
    res = tg.plan(robot, limits, P, k)
    batch_s = time.perf_counter() - t0
    ipopt = []
    for i in range(min(n_ipopt, paths)):
        r = solve_ipopt(robot, limits, P[i], k)
        ipopt.append(dict(T=r.T, success=bool(r.success), wall_s=r.wall_time))
    gaps = [(res[i].T - r["T"]) / r["T"] for i, r in enumerate(ipopt) if r["success"] and res[i].certified]
    return dict(command="python " + " ".join(sys.argv), waypoints=w, intervals=k, paths=paths, compile_batch_s=compile_s[paths], compile_single_s=compile_s[1],
                single_s=single_s, batch_wall_s=batch_s, batch_per_path_s=batch_s / paths,
                certified=res.status.count("certified"), statuses=res.status, T=res.T.tolist(),
                ipopt=ipopt, gaps=gaps, machine=machine(), commit=source_commit())


def cell_file(w: int, k: int) -> Path:
    """The raw result of the cell of w waypoints and k intervals per segment."""
    return RESULTS / "raw" / f"fig6_{w:02d}x{k:02d}.json"


def report():
    cells = [json.loads(f.read_text()) for f in sorted((RESULTS / "raw").glob("fig6_*.json"))]
    cells.sort(key=lambda c: (c["intervals"], c["waypoints"]))
    med = lambda xs: float(np.median(xs)) if len(xs) else None
    fmt = lambda x, f=".3g": "n/a" if x is None else format(x, f)
    spread = lambda xs: f" [{min(xs):.3g}-{max(xs):.3g}]" if len(xs) > 1 else ""
    rows = []
    for c in cells:
        ip = [r["wall_s"] for r in c["ipopt"]]
        rows.append(dict(waypoints=c["waypoints"], intervals=c["intervals"], paths=c["paths"],
                         single_median_s=med(c["single_s"]), single_n=len(c["single_s"]),
                         single_spread=spread(c["single_s"]), ipopt_spread=spread(ip),
                         batch_per_path_s=c["batch_per_path_s"], ipopt_median_s=med(ip), ipopt_n=len(ip),
                         certified=f"{c['certified']}/{c['paths']}",
                         gap_mean=float(np.mean(c["gaps"])) if c["gaps"] else None,
                         gap_max_abs=float(np.max(np.abs(c["gaps"]))) if c["gaps"] else None,
                         compile_batch_s=c["compile_batch_s"], compile_single_s=c["compile_single_s"],
                         commit=c.get("commit", "not recorded"), load=c["machine"]["load_average"]))
    commands = sorted({c.get("command", "(not recorded)") for c in cells})
    out = dict(commands=commands,
               date=datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
               versions=versions(), machine=cells[0]["machine"] if cells else None, rows=rows)
    (RESULTS / "fig6.json").write_text(json.dumps(out, indent=1))
    md = ["# Fig. 6: computation time per path against waypoints and intervals per segment (ur5, limit set A)", "",
          "- commands (each cell records its own), then `python benchmarks/fig6_computation_time.py report`:",
          *[f"  - `{c}`" for c in commands],
          f"- date: {out['date']}; versions: {out['versions']}",
          f"- machine: {out['machine']['cores']} cores, {out['machine']['cpu']}" if cells else "- no cells",
          "- times are seconds per path: JAX single = one path per tg.plan call (median), JAX batched = one call "
          "on all the cell's paths / paths, IPOPT = one path (median); [min-max] over the paths timed; "
          "compile times apart; load = the 1, 5 and 15 min load averages at the cell's end (other jobs on the 2 cores "
          "slow JAX, which uses both cores when it has them, more than single-threaded IPOPT); code = the totgc_jax "
          "commit the cell ran", "",
          "| waypoints | intervals | paths | JAX single (n) | JAX batched | IPOPT (n) | certified | gap mean / max | "
          "compile batch / single | load | code |",
          "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|---|"]
    for r in rows:
        md.append(f"| {r['waypoints']} | {r['intervals']} | {r['paths']} | {fmt(r['single_median_s'])}{r['single_spread']} ({r['single_n']}) | "
                  f"{fmt(r['batch_per_path_s'])} | {fmt(r['ipopt_median_s'])}{r['ipopt_spread']} ({r['ipopt_n']}) | {r['certified']} | "
                  f"{fmt(None if r['gap_mean'] is None else 100 * r['gap_mean'])}% / "
                  f"{fmt(None if r['gap_max_abs'] is None else 100 * r['gap_max_abs'])}% | "
                  f"{r['compile_batch_s']:.0f} / {r['compile_single_s']:.0f} | {', '.join(f'{x:.1f}' for x in r['load'])} | {r['commit']} |")
    (RESULTS / "fig6.md").write_text("\n".join(md) + "\n")
    print("\n".join(md))
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(10, 4.5))
    for k, color in zip(sorted({r["intervals"] for r in rows}), ["C0", "C1", "C2", "C3"]):
        sel = [r for r in rows if r["intervals"] == k]
        x = [r["waypoints"] for r in sel]
        for key, style, label in (("single_median_s", "o-", "JAX, one path per call"),
                                  ("batch_per_path_s", "s--", "JAX, batched (per path)"),
                                  ("ipopt_median_s", "^:", "CasADi + IPOPT")):
            y = [r[key] if r[key] is not None else np.nan for r in sel]
            ax.plot(x, y, style, color=color, label=f"{label}, {k} intervals/segment")
    ax.set_yscale("log")
    ax.set_xlabel("number of waypoints")
    ax.set_ylabel("computation time per path (s)")
    ax.set_title("TOTG-C computation time (ur5, limit set A)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, ncol=1, loc="upper left", bbox_to_anchor=(1.01, 1.0))  # beside the axes, off the data
    fig.tight_layout()
    fig.savefig(RESULTS / "fig6.png", dpi=120)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("part", choices=["run", "report"])
    ap.add_argument("--waypoints", type=int, nargs="+", default=[2, 4, 6, 8, 10])
    ap.add_argument("--intervals", type=int, nargs="+", default=[5, 10, 15])
    ap.add_argument("--paths", type=int, default=20)
    ap.add_argument("--single", type=int, default=5)
    ap.add_argument("--ipopt-paths", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--force", action="store_true", help="redo cells already in benchmarks/results/raw")
    args = ap.parse_args(argv)
    if args.part == "report":
        return report()
    todo = []
    for k in args.intervals:
        for w in args.waypoints:
            if cell_file(w, k).exists() and not args.force:
                print(f"{w} waypoints x {k}: in {cell_file(w, k)}, skipped (--force redoes it)", flush=True)
            else:
                todo.append((w, k))
    if len(todo) > 1:  # one process per cell: a process that compiled ~10 solvers ran out of LLVM section memory
        flags = ["--paths", args.paths, "--single", args.single, "--ipopt-paths", args.ipopt_paths, "--seed", args.seed]
        for w, k in todo:
            subprocess.run([sys.executable, __file__, "run", "--waypoints", str(w), "--intervals", str(k),
                            *map(str, flags), *(["--force"] if args.force else [])], check=True)
        return
    if not todo:
        return
    (w, k), = todo
    import jax

    import totgc_jax as tg

    jax.config.update("jax_compilation_cache_dir", tempfile.mkdtemp(prefix="totgc_fig6_"))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    robot = tg.load_robot("ur5")
    limits = limit_set(robot, "A")
    (RESULTS / "raw").mkdir(parents=True, exist_ok=True)
    cell = run_cell(robot, limits, w, k, args.paths, args.single, args.ipopt_paths, args.seed)
    cell_file(w, k).write_text(json.dumps(cell, indent=1))
    print(f"{w} waypoints x {k}: single {np.median(cell['single_s']) if cell['single_s'] else float('nan'):.2f}s, "
          f"batched {cell['batch_per_path_s']:.2f}s/path, IPOPT "
          f"{np.median([r['wall_s'] for r in cell['ipopt']]) if cell['ipopt'] else float('nan'):.2f}s, "
          f"{cell['certified']}/{cell['paths']} certified", flush=True)


if __name__ == "__main__":
    main()
