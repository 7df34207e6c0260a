"""Where the JAX solve's T differs from IPOPT's: the IPOPT optimum inside the JAX model.

    python benchmarks/gap_probe.py --limit-set B --paths 12 13

For each path with an IPOPT result under benchmarks/results/raw/ (planner_vs_ipopt.py, which keeps
IPOPT's durations and accelerations): the JAX solve from its own warm start (as ``tg.plan``),
IPOPT's point encoded as a JAX decision vector (its largest scaled constraint value in the JAX
model at the final smoothing temperature), and the JAX solver started from IPOPT's point at that
temperature. If the JAX solver stays at IPOPT's T from there, the two models agree and the gap
is the JAX solver's path to its optimum (a worse local optimum, or a stop before convergence);
if it leaves, the models differ. Per-segment durations of both optima are printed. Writes
benchmarks/results/gap_probe_<robot>_<set>.{md,json}.
"""
from __future__ import annotations

import argparse
import datetime
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from planner_vs_ipopt import ipopt_runs, limit_set, machine, random_paths, write_results  # noqa: E402


def probe(robot, limits, W, ip: dict, intervals: int) -> dict:
    import jax
    import jax.numpy as jnp

    from totgc_jax import planner
    from totgc_jax.problem import nlp
    from totgc_jax.baselines.ipopt import rollout
    from totgc_jax.problem.grid import Grid
    from totgc_jax.solver import alm

    grid = Grid.make(intervals, W.shape[0] - 1)
    layout = nlp.Layout(grid, robot.n)
    opts = alm.ALMOptions()
    with jax.enable_x64(True):
        Wj = jnp.asarray(W)
        sol = planner._solve_batch(robot, limits, Wj[None], grid, opts, True)
        x_jax, d0 = sol.x[0], sol.d0[0]
        dur_jax = np.asarray(nlp.decode(layout, x_jax, Wj, d0, limits)[0])
        durations, u = jnp.asarray(ip["durations"]), jnp.asarray(ip["qdd"])
        _, qd = rollout(np.asarray(W[0]), np.repeat(np.asarray(durations) / grid.m, grid.m), np.asarray(u))
        V = qd[np.asarray(grid.waypoint_index)]
        x_ip = nlp.encode(layout, durations, V, u, d0, limits)
        temp = float(opts.temperature_min)
        g_ip = nlp.constraint_values(layout, x_ip, Wj, d0, robot, limits, jnp.asarray(temp))
        g_jax = nlp.constraint_values(layout, x_jax, Wj, d0, robot, limits, jnp.asarray(temp))
        from_ip = jax.jit(lambda x: planner._solve_alm(robot, layout, limits, Wj, d0, x,
                                                       opts._replace(temperature0=temp)))(x_ip)
        dur_from_ip = np.asarray(nlp.decode(layout, from_ip.x, Wj, d0, limits)[0])
        return dict(T_ipopt=float(np.sum(ip["durations"])), T_jax=float(dur_jax.sum()),
                    T_jax_from_ipopt=float(dur_from_ip.sum()),
                    ipopt_max_g_in_jax_model=float(jnp.max(g_ip)), jax_max_g=float(jnp.max(g_jax)),
                    from_ipopt_converged=bool(from_ip.converged), from_ipopt_violation=float(from_ip.violation),
                    durations_ipopt=list(map(float, ip["durations"])), durations_jax=dur_jax.tolist(),
                    durations_jax_from_ipopt=dur_from_ip.tolist())


def main(argv=None):
    import totgc_jax as tg

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robot", default="ur5")
    ap.add_argument("--limit-set", default="B", choices=["A", "B"])
    ap.add_argument("--paths", type=int, nargs="+", required=True)
    args = ap.parse_args(argv)
    robot = tg.load_robot(args.robot)
    limits = limit_set(robot, args.limit_set)
    P = random_paths(robot, limits, args.limit_set, max(args.paths) + 1, 10, 0)
    runs = ipopt_runs(f"{args.robot}_{args.limit_set}_10x10_s0")
    out = dict(command="python benchmarks/gap_probe.py " + " ".join(sys.argv[1:] if argv is None else argv),
               date=datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
               machine=machine(), paths={})
    for i in args.paths:
        if "durations" not in runs.get(str(i), {}):
            print(f"path {i}: no IPOPT solution kept, skipped", flush=True)
            continue
        out["paths"][str(i)] = r = probe(robot, limits, P[i], runs[str(i)], 10)
        print(f"path {i}: IPOPT {r['T_ipopt']:.5f}  JAX {r['T_jax']:.5f}  JAX from IPOPT {r['T_jax_from_ipopt']:.5f}  "
              f"IPOPT max g in JAX model {r['ipopt_max_g_in_jax_model']:.2e}", flush=True)
    md = [f"# IPOPT's optimum in the JAX model: {args.robot}, limit set {args.limit_set}", "",
          f"- command: `{out['command']}`", f"- date: {out['date']}",
          f"- machine: {out['machine']['cores']} cores, load average {out['machine']['load_average']}", "",
          "| path | T IPOPT (s) | T JAX (s) | gap | IPOPT's max scaled g in the JAX model | T JAX from IPOPT's point (s) | vs IPOPT |",
          "|---|---|---|---|---|---|---|"]
    for i, r in out["paths"].items():
        md.append(f"| {i} | {r['T_ipopt']:.5f} | {r['T_jax']:.5f} | {100 * (r['T_jax'] / r['T_ipopt'] - 1):+.3f}% | "
                  f"{r['ipopt_max_g_in_jax_model']:.2e} | {r['T_jax_from_ipopt']:.5f} | "
                  f"{100 * (r['T_jax_from_ipopt'] / r['T_ipopt'] - 1):+.3f}% |")
    md += ["", "Segment durations (s):", ""]
    for i, r in out["paths"].items():
        md.append(f"- path {i}: IPOPT {np.round(r['durations_ipopt'], 3).tolist()}; "
                  f"JAX {np.round(r['durations_jax'], 3).tolist()}")
    name = f"gap_probe_{args.robot}_{args.limit_set}"
    write_results(name, out, md)


if __name__ == "__main__":
    main()
