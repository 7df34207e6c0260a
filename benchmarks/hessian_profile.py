"""What one Newton step costs: the pieces of problem/hessian.merit_derivatives timed apart, against one
merit evaluation (value, and value with gradient), on one random path.

    python benchmarks/hessian_profile.py --robot ur5 --limit-set B --waypoints 10 --intervals 10

Writes benchmarks/results/hessian_profile_<robot>_<set>_<W>x<K>.{md,json}. Each piece is jit-compiled on
its own and timed as the median of 7 calls after one warm-up; the pieces overlap (the whole is not their sum).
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


def timed(f, *args):
    import jax

    f = jax.jit(f)
    t0 = time.perf_counter()
    jax.block_until_ready(f(*args))
    compile_s = time.perf_counter() - t0
    runs = []
    for _ in range(7):
        t0 = time.perf_counter()
        jax.block_until_ready(f(*args))
        runs.append(time.perf_counter() - t0)
    return float(np.median(runs)), compile_s


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robot", default="ur5")
    ap.add_argument("--limit-set", default="B", choices=["A", "B"])
    ap.add_argument("--waypoints", type=int, default=10)
    ap.add_argument("--intervals", type=int, default=10)
    args = ap.parse_args(argv)
    import jax
    import jax.numpy as jnp

    from totgc_jax.problem import hessian, nlp
    from totgc_jax.problem.grid import Grid
    from totgc_jax.solver import linear

    robot = tg.load_robot(args.robot)
    limits = limit_set(robot, args.limit_set)
    W0 = random_paths(robot, limits, args.limit_set, 1, args.waypoints, 0)[0]
    layout = nlp.Layout(Grid.make(args.intervals, args.waypoints - 1), robot.n)
    n, m, N, M = robot.n, layout.grid.m, layout.grid.N, layout.grid.M
    out = dict(command=" ".join(sys.argv), versions=versions(), machine=machine(), pieces={})
    with jax.enable_x64(True):
        W = jnp.asarray(W0)
        d0 = nlp.initial_durations(W, limits)
        x = jnp.asarray(np.random.default_rng(0).normal(size=layout.size) * 0.1)
        temp, rho = 0.01, 100.0
        g = nlp.constraint_values(layout, x, W, d0, robot, limits, temp)
        lam = jnp.zeros_like(g) + 0.01

        def merit(x):
            g = nlp.constraint_values(layout, x, W, d0, robot, limits, temp)
            return nlp.objective(layout, x, W, d0, limits) + jnp.sum(jnp.maximum(0, lam + rho * g) ** 2 - lam**2) / (2 * rho)

        st = nlp.states(layout, x, W, d0, limits)
        P = jnp.concatenate([st.q, st.qd, jnp.broadcast_to(st.u[:, None], st.q.shape)], axis=-1)
        torques = lambda P: hessian._torques(robot, P)

        def torque_jacobian_reverse(P):
            vjp = jax.vjp(torques, P)[1]
            return jax.lax.map(lambda k: vjp(jnp.zeros(P.shape[:-1] + (n,), P.dtype).at[..., k].set(1.0))[0],
                               jnp.arange(n))

        pieces = {
            "merit value": (merit, x),
            "merit value and gradient": (jax.value_and_grad(merit), x),
            "torques at every node": (torques, P),
            "torque Jacobian at every node (3n forward tangents)": (
                lambda P: jax.lax.map(lambda k: jax.jvp(torques, (P,), (jnp.zeros_like(P).at[..., k].set(1.0),))[1],
                                      jnp.arange(3 * n)), P),
            "torque Jacobian at every node (n reverse passes, as merit_derivatives)": (
                torque_jacobian_reverse, P),
        }
        _, grad, H, _ = jax.jit(lambda x: hessian.merit_derivatives(layout, x, W, d0, robot, limits, temp, lam, rho,
                                                                    hessian.COUPLED_ROWS, 0.03 * temp))(x)
        shift = 1e-4 * float(jnp.max(jnp.abs(H.blocks)))
        pieces["Newton step's solve: the Hessian's segment blocks and coupled rows (solver/linear.BlockHessian)"] = (
            lambda H, g: H.solve(shift, g), H, grad)
        pieces["the same solve with the dense matrix: formed, one Cholesky factor (solver/linear.DenseHessian)"] = (
            lambda H, g: linear.DenseHessian(H.matrix()).solve(shift, g), H, grad)
        for k in (0, hessian.COUPLED_ROWS):
            pieces[f"merit_derivatives, {k} coupled rows"] = (
                lambda x, k=k: hessian.merit_derivatives(layout, x, W, d0, robot, limits, temp, lam, rho, k,
                                                         0.03 * temp), x)
        pieces[f"merit_derivatives, {hessian.COUPLED_ROWS} coupled rows, RMS rows weighted 0 (the peak-only stage)"] = (
            lambda x, w: hessian.merit_derivatives(layout, x, W, d0, robot, limits, temp, lam, rho, hessian.COUPLED_ROWS,
                                                   0.03 * temp, w), x, jnp.asarray(0.0))
        for name, (f, *a) in pieces.items():
            run_s, compile_s = timed(f, *a)
            out["pieces"][name] = dict(run_s=run_s, compile_s=compile_s)
            print(f"{name}: {run_s * 1e3:.1f} ms (compile {compile_s:.1f} s)", flush=True)
    out["machine_after"] = machine()
    md = [f"# One Newton step's pieces: {args.robot}, set {args.limit_set}, {args.waypoints} waypoints x "
          f"{args.intervals} intervals ({layout.size} variables, {g.shape[0]} rows, {M * 9} nodes)", "",
          f"`{out['command']}` at commit {out['versions']['commit']}; load average before "
          f"{out['machine']['load_average']}, after {out['machine_after']['load_average']}. Median of 7 calls.", "",
          "| piece | run [ms] | compile [s] |", "|---|---|---|"]
    md += [f"| {k} | {v['run_s'] * 1e3:.1f} | {v['compile_s']:.1f} |" for k, v in out["pieces"].items()]
    write_results(f"hessian_profile_{args.robot}_{args.limit_set}_{args.waypoints}x{args.intervals}", out, md)


if __name__ == "__main__":
    main()
