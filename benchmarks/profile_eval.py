"""Cost of the solver's work at full size: one merit evaluation (value + gradient) and its pieces,
the number of evaluations per solve, and whole solves; optionally against a committed version.

    python benchmarks/profile_eval.py [--baseline HEAD] [--batch 1 8] [--solve 3] [--batched 3]

ur5, limit set B and the seeded paths of benchmarks/planner_vs_ipopt.py (20 paths drawn, as there),
10 waypoints, 10 intervals per segment, float64. Each timed function is jit-compiled and timed
after a warm-up call (block_until_ready): every round calls each function in turn (interleaved,
so a change of machine load hits all alike), and the minimum and median over the rounds are
reported, with the process CPU time (median). Pieces ("+vjp": value and the reverse pass for a
fixed random cotangent): the motion (decode, rollout, node states), inverse dynamics at the 9
nodes of every interval, the peak constraints, the RMS constraints (whole and windows); "merit" is
what the inner solver evaluates: objective + augmented-Lagrangian penalty, value and gradient.
Every function of a batch of B paths is timed vectorised (vmap, as the baseline solver ran) and one
path after the other (lax.map, as the solver runs on a CPU now; for B = 1 the plain function).
``--baseline REV`` imports the package as committed at git revision REV (extracted to a temporary
folder as ``totgc_base``) and times it in the same rounds; ratios are current / baseline.
``--solve K``: K paths planned one per call (``planner._solve_batch`` on one path, then the float64
rebuild and certificate), current and baseline alternating; ``--batched K``: the same K paths in
one call. ``--stages K``: where a solve's time goes, for K paths planned one per call: the
evaluations of each stage (the coarse and full-grid peak-only warm starts, the full problem), the
cost of one evaluation of each stage's problem, and their product against the measured wall time
(the rest is the L-BFGS steps and the outer iterations' updates). ``--batch`` with no sizes skips
the evaluation profile. Writes benchmarks/results/<--name>.{json,md} (default profile_eval).
"""
from __future__ import annotations

import argparse
import datetime
import importlib
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import jax
import jax.numpy as jnp

import totgc_jax as tg

sys.path.insert(0, str(Path(__file__).parent))
from planner_vs_ipopt import limit_set, machine, random_paths  # noqa: E402

RESULTS = Path(__file__).parent / "results"
WAYPOINTS, INTERVALS, DRAWN = 10, 10, 20


def baseline_package(rev: str):
    """The totgc_jax package as committed at ``rev``, imported as ``totgc_base``."""
    root = Path(tempfile.mkdtemp(prefix="totgc_base_"))
    repo = Path(__file__).resolve().parent.parent
    archive = subprocess.run(["git", "archive", rev, "totgc_jax"], cwd=repo, check=True, capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", str(root)], input=archive, check=True)
    (root / "totgc_jax").rename(root / "totgc_base")
    sys.path.insert(0, str(root))
    return importlib.import_module("totgc_base")


def interleaved(fns: dict, rounds: int) -> dict:
    """{name: (fn, args)} -> {name: {min_ms, median_ms, cpu_ms}}, each round calling every fn once."""
    wall = {k: [] for k in fns}
    cpu = {k: [] for k in fns}
    for f, a in fns.values():
        jax.block_until_ready(f(*a))
    for _ in range(rounds):
        for k, (f, a) in fns.items():
            t0, c0 = time.perf_counter(), time.process_time()
            jax.block_until_ready(f(*a))
            wall[k].append(time.perf_counter() - t0)
            cpu[k].append(time.process_time() - c0)
    return {k: dict(min_ms=1e3 * min(wall[k]), median_ms=1e3 * float(np.median(wall[k])),
                    cpu_ms=1e3 * float(np.median(cpu[k]))) for k in fns}


def functions(pkg, robot, limits, layout, rho: float = 1e3, temperature: float = 0.01) -> dict:
    """{name: f(x, lam, W, d0) for one path} of package ``pkg``: the merit and its pieces."""
    nlp = importlib.import_module(pkg.__name__ + ".problem.nlp")
    C = importlib.import_module(pkg.__name__ + ".problem.constraints")
    grid = importlib.import_module(pkg.__name__ + ".problem.grid")
    dyn = importlib.import_module(pkg.__name__ + ".robot.dynamics")

    def merit(x, lam, W, d0):
        g = nlp.constraint_values(layout, x, W, d0, robot, limits, temperature)
        return nlp.objective(layout, x, W, d0, limits) + jnp.sum(jnp.maximum(0.0, lam + rho * g) ** 2 - lam**2) / (2 * rho)

    def states(x, W, d0):
        st = nlp.states(layout, x, W, d0, limits)
        return (st.h, st.u, nlp.knots(st)[1], st.q, st.qd, grid.vertex_positions(st.q[:, 0], st.qd[:, 0], st.u, st.h))

    def torque(qn, qdn, u):
        return dyn.inverse_dynamics(robot, qn, qdn, jnp.broadcast_to(u[:, None], qn.shape))

    def rms(h, qdn, tau, W):
        rest = dyn.gravity(robot, jnp.stack([W[0], W[-1]]))
        return C.rms_constraints(limits, h, qdn**2, tau**2, rest[0], rest[1], jnp.asarray(temperature, h.dtype))

    # each piece: (function, its arguments from the states of x)
    return dict(
        merit=(jax.value_and_grad(merit), lambda x, lam, W, d0, s, tau: (x, lam, W, d0)),
        states=(states, lambda x, lam, W, d0, s, tau: (x, W, d0)),
        torque=(torque, lambda x, lam, W, d0, s, tau: (s[3], s[4], s[1])),
        peak=(lambda qn, qv, qd, u, tau: C.peak_constraints(limits, qn, qv, qd, u, tau),
              lambda x, lam, W, d0, s, tau: (s[3], s[5], s[2], s[1], tau)),
        rms=(rms, lambda x, lam, W, d0, s, tau: (s[0], s[4], tau, W)),
    )


def with_vjp(f):
    """f(*a) -> (f(*a), reverse pass of f for a fixed random cotangent)."""
    def g(*a):
        out, pull = jax.vjp(f, *a)
        ct = jax.tree_util.tree_map(lambda o: jnp.asarray(np.random.default_rng(0).normal(size=o.shape), o.dtype), out)
        return out, pull(ct)
    return g


def profile(args, robot, limits, P, packages) -> dict:
    from totgc_jax.problem import nlp
    from totgc_jax.problem.grid import Grid

    layout = nlp.Layout(Grid.make(INTERVALS, WAYPOINTS - 1), robot.n)
    rng = np.random.default_rng(1)
    out = {}
    with jax.enable_x64(True):
        cur = functions(tg, robot, limits, layout)
        states = jax.jit(jax.vmap(cur["states"][0]))
        torque = jax.jit(jax.vmap(cur["torque"][0]))
        for B in args.batch:
            W = jnp.asarray(P[:B])
            d0 = jax.vmap(lambda w: nlp.initial_durations(w, limits))(W)
            x = jnp.asarray(rng.normal(0.0, 0.3, (B, layout.size)))
            m = jax.eval_shape(lambda *a: nlp.constraint_values(layout, *a, robot, limits, 0.01), x[0], W[0], d0[0]).shape[0]
            lam = jnp.asarray(rng.exponential(1e-3, (B, m)) * (rng.uniform(size=(B, m)) < 0.02))
            s = states(x, W, d0)
            tau = torque(s[3], s[4], s[1])
            fns = {}
            for label, pkg in packages.items():  # the baseline's merit and RMS constraints only
                for name, (f, pick) in functions(pkg, robot, limits, layout).items():
                    if label != "current" and name not in ("merit", "rms"):
                        continue
                    if name != "merit":
                        f, name = with_vjp(f), name + " +vjp"
                    a = pick(x, lam, W, d0, s, tau)
                    fns[f"{label}: {name}, vmap"] = (jax.jit(jax.vmap(f)), a)
                    fns[f"{label}: {name}, lax.map"] = (jax.jit(lambda *a, f=f: jax.lax.map(lambda b: f(*b), a)), a)
            out[f"B={B}"] = interleaved(fns, args.rounds)
            for k, v in out[f"B={B}"].items():
                print(f"B={B} {k:40s} min {v['min_ms']:8.2f} ms  median {v['median_ms']:8.2f}  cpu {v['cpu_ms']:8.2f}", flush=True)
    return out


def solves(args, robot, limits, P, packages) -> dict:
    """Paths planned one per call and in one batched call, with every package."""
    from totgc_jax.problem.grid import Grid

    grid = Grid.make(INTERVALS, WAYPOINTS - 1)
    out = dict(single=[], batched=[])

    compiled = {}  # (package, batch size) -> the compiled solve (compiled before any timing)
    for label, pkg in packages.items():
        planner = importlib.import_module(pkg.__name__ + ".planner")
        alm = importlib.import_module(pkg.__name__ + ".solver.alm")
        with jax.enable_x64(True):
            for B in sorted({1, args.batched} - {0}):
                compiled[label, B] = planner._solve_batch.lower(robot, limits, jnp.asarray(P[:B]), grid,
                                                                alm.ALMOptions(), True).compile()

    def run(label, W):
        planner = importlib.import_module(packages[label].__name__ + ".planner")
        with jax.enable_x64(True):
            Wj = jnp.asarray(W)
            t0 = time.perf_counter()
            sol = jax.device_get(jax.block_until_ready(compiled[label, W.shape[0]](robot, limits, Wj)))
            wall = time.perf_counter() - t0
        rows = []
        if hasattr(planner, "_path_results"):
            results = planner._path_results(robot, limits, grid, sol, np.asarray(W))
        else:  # a baseline from before the paths of a batch were certified together
            results = [planner._path_result(robot, limits, grid, sol, j, W[j]) for j in range(W.shape[0])]
        for r in results:
            rows.append(dict(T=r.T, status=r.status, converged=r.converged, worst_ratio=r.certificate.worst_ratio,
                             outer=r.outer_iterations, inner=r.inner_iterations))
        return wall, rows

    for i in range(args.solve):
        for label in packages:
            wall, (row,) = run(label, P[i:i + 1])
            out["single"].append(dict(path=i, code=label, wall_s=wall, ms_per_eval=1e3 * wall / row["inner"], **row))
            print(out["single"][-1], flush=True)
    if args.batched:
        for label in packages:
            wall, rows = run(label, P[:args.batched])
            out["batched"].append(dict(code=label, paths=args.batched, wall_s=wall, per_path_s=wall / args.batched,
                                       paths_detail=rows))
            print(out["batched"][-1], flush=True)
    return out


def stages(args, robot, limits, P) -> dict:
    """Evaluations and estimated time per stage of ``--stages`` paths planned one per call (current code)."""
    from totgc_jax import planner
    from totgc_jax.problem import nlp
    from totgc_jax.problem.grid import Grid
    from totgc_jax.solver.alm import ALMOptions

    grid = Grid.make(INTERVALS, WAYPOINTS - 1)
    peak = limits.peak_only()
    problems = {"coarse peak-only": (nlp.Layout(grid.coarsen(grid.warm_start_factor()), robot.n), peak),
                "full-grid peak-only": (nlp.Layout(grid, robot.n), peak),
                "full": (nlp.Layout(grid, robot.n), limits)}
    rng = np.random.default_rng(1)
    with jax.enable_x64(True):
        W = jnp.asarray(P[0])
        d0 = nlp.initial_durations(W, limits)
        fns = {}
        for name, (layout, lim) in problems.items():
            x = jnp.asarray(rng.normal(0.0, 0.3, layout.size))
            m = jax.eval_shape(lambda x: nlp.constraint_values(layout, x, W, d0, robot, lim, 0.01), x).shape[0]
            fns[name] = (jax.jit(functions(tg, robot, lim, layout)["merit"][0]), (x, jnp.zeros(m), W, d0))
        cost = interleaved(fns, args.rounds)
        solve = planner._solve_batch.lower(robot, limits, W[None], grid, ALMOptions(), True).compile()
        rows = []
        for i in range(args.stages):
            t0 = time.perf_counter()
            sol = jax.device_get(jax.block_until_ready(solve(robot, limits, jnp.asarray(P[i:i + 1]))))
            wall = time.perf_counter() - t0
            evals = dict(zip(problems, [int(e) for e in sol.warm_start_iterations[0]] + [int(sol.inner_iterations[0])]))
            estimate = {k: e * cost[k]["median_ms"] / 1e3 for k, e in evals.items()}
            rows.append(dict(path=i, wall_s=wall, evaluations=evals, estimated_s=estimate,
                             outer_full=int(sol.outer_iterations[0])))
            print(rows[-1], flush=True)
    return dict(ms_per_evaluation={k: v["median_ms"] for k, v in cost.items()}, paths=rows)


def markdown(out: dict) -> str:
    md = [f"# Profile of one solver evaluation and of whole solves (ur5, set B, {WAYPOINTS} waypoints, "
          f"{INTERVALS} intervals per segment, float64)", "", f"- command: `{out['command']}`",
          f"- date: {out['date']}, jax {out['jax']}",
          f"- machine: {out['machine']['cores']} cores, {out['machine']['cpu']}; load average before "
          f"{', '.join(f'{x:.1f}' for x in out['machine']['load_average'])}, after "
          f"{', '.join(f'{x:.1f}' for x in out['machine_after']['load_average'])}",
          f"- sizes: {out['sizes']}", "",
          "Times in ms per call (all paths of the batch): minimum and median over interleaved rounds, "
          "median process CPU time.", ""]
    for B, rows in out["profile"].items():
        md += [f"## {B}", "", "| function | min | median | CPU |", "|---|---|---|---|"]
        md += [f"| {k} | {v['min_ms']:.2f} | {v['median_ms']:.2f} | {v['cpu_ms']:.2f} |" for k, v in rows.items()]
        md.append("")
    sv = out.get("solves", {})
    if sv.get("single"):
        md += ["## Paths planned one per call", "", "| path | code | wall (s) | ms / evaluation | outer | inner | T (s) | status | worst ratio |",
               "|---|---|---|---|---|---|---|---|---|"]
        md += [f"| {r['path']} | {r['code']} | {r['wall_s']:.1f} | {r['ms_per_eval']:.1f} | {r['outer']} | {r['inner']} | "
               f"{r['T']:.6f} | {r['status']} | {r['worst_ratio']:.6f} |" for r in sv["single"]]
        md.append("")
    if sv.get("batched"):
        md += ["## Paths planned in one call", "", "| code | paths | wall (s) | per path (s) | T (s) | inner |", "|---|---|---|---|---|---|"]
        for r in sv["batched"]:
            Ts = ", ".join(f"{p['T']:.6f}" for p in r["paths_detail"])
            inner = ", ".join(str(p["inner"]) for p in r["paths_detail"])
            md.append(f"| {r['code']} | {r['paths']} | {r['wall_s']:.1f} | {r['per_path_s']:.1f} | {Ts} | {inner} |")
        md.append("")
    st = out.get("stages")
    if st:
        names = list(st["ms_per_evaluation"])
        md += ["## Where a solve's time goes (paths planned one per call)", "",
               "ms per evaluation (merit value + gradient, median): "
               + ", ".join(f"{k} {v:.2f}" for k, v in st["ms_per_evaluation"].items()) + ".",
               "Estimated seconds = evaluations x ms per evaluation; the rest of the wall time is the L-BFGS "
               "steps and the outer iterations' updates.", "",
               "| path | wall (s) | " + " | ".join(f"{k}: evaluations (est. s)" for k in names) + " | rest (s) |",
               "|---|---|" + "---|" * len(names) + "---|"]
        for r in st["paths"]:
            rest = r["wall_s"] - sum(r["estimated_s"].values())
            md.append(f"| {r['path']} | {r['wall_s']:.1f} | "
                      + " | ".join(f"{r['evaluations'][k]} ({r['estimated_s'][k]:.1f})" for k in names)
                      + f" | {rest:.1f} |")
        md.append("")
    return "\n".join(md) + "\n"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, nargs="*", default=[1, 8], help="batch sizes of the evaluation profile")
    ap.add_argument("--rounds", type=int, default=20)
    ap.add_argument("--baseline", default=None, help="git revision to compare against (e.g. HEAD)")
    ap.add_argument("--solve", type=int, default=0, help="paths planned one per call")
    ap.add_argument("--batched", type=int, default=0, help="paths planned in one call")
    ap.add_argument("--stages", type=int, default=0, help="paths whose solve time is split by stage")
    ap.add_argument("--name", default="profile_eval")
    args = ap.parse_args(argv)
    robot = tg.load_robot("ur5")
    limits = limit_set(robot, "B")
    P = random_paths(robot, limits, "B", DRAWN, WAYPOINTS, 0)
    packages = {"current": tg}
    if args.baseline:
        packages["baseline"] = baseline_package(args.baseline)
    from totgc_jax.problem import nlp
    from totgc_jax.problem.grid import Grid

    layout = nlp.Layout(Grid.make(INTERVALS, WAYPOINTS - 1), robot.n)
    out = dict(command="python benchmarks/profile_eval.py " + " ".join(sys.argv[1:] if argv is None else argv),
               date=datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
               jax=jax.__version__, machine=machine(),
               sizes=dict(decision_variables=layout.size, intervals=layout.grid.M, nodes=9 * layout.grid.M))
    out["profile"] = profile(args, robot, limits, P, packages)
    if args.solve or args.batched:
        out["solves"] = solves(args, robot, limits, P, packages)
    if args.stages:
        out["stages"] = stages(args, robot, limits, P)
    out["machine_after"] = machine()
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / f"{args.name}.json").write_text(json.dumps(out, indent=1))
    (RESULTS / f"{args.name}.md").write_text(markdown(out))


if __name__ == "__main__":
    main()
