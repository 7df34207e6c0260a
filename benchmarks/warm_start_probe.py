"""Probe: the peak-only problem on the full grid as an extra warm-start stage (as IPOPT's warm start does).

    python benchmarks/warm_start_probe.py 13 12 1

ur5, limit set B, the seeded paths of benchmarks/planner_vs_ipopt.py, 10 waypoints, 10 intervals per
segment, float64. The solve of planner._solve_batch with one more stage between the coarse peak-only
solve and the full problem: the peak-only problem on the full grid. Prints the solver's T (not yet
certified) per path; compare with T of benchmarks/results/planner_vs_ipopt_ur5_B.md. Results of
2026-12-17 in benchmarks/results/warm_start_probe.md.
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from planner_vs_ipopt import limit_set, random_paths  # noqa: E402


def main(argv=None):
    import jax
    import jax.numpy as jnp

    import totgc_jax as tg
    from totgc_jax.planner import _solve_alm
    from totgc_jax.problem import nlp
    from totgc_jax.problem.grid import Grid
    from totgc_jax.solver import alm

    robot = tg.load_robot("ur5")
    limits = limit_set(robot, "B")
    P = random_paths(robot, limits, "B", 20, 10, 0)
    grid, opts = Grid.make(10, 9), alm.ALMOptions()
    full, factor = nlp.Layout(grid, robot.n), grid.warm_start_factor()
    coarse, peak = nlp.Layout(grid.coarsen(factor), robot.n), limits.peak_only()

    @jax.jit
    def one(W):
        d0 = nlp.initial_durations(W, limits)
        r0 = _solve_alm(robot, coarse, peak, W, d0, jnp.zeros(coarse.size, W.dtype), opts)
        durations, V, u = nlp.decode(coarse, r0.x, W, d0, peak)
        x1 = nlp.encode(full, durations, V, jnp.repeat(u, factor, axis=0), d0, peak)
        r1 = _solve_alm(robot, full, peak, W, d0, x1, opts)  # peak-only on the full grid
        durations, V, u = nlp.decode(full, r1.x, W, d0, peak)
        r = _solve_alm(robot, full, limits, W, d0, nlp.encode(full, durations, V, u, d0, limits), opts)
        return jnp.sum(nlp.decode(full, r.x, W, d0, limits)[0]), r.converged, r.inner_iterations, r.violation

    with jax.enable_x64(True):
        for i in [int(a) for a in (sys.argv[1:] if argv is None else argv)]:
            t0 = time.perf_counter()
            T, converged, evaluations, violation = one(jnp.asarray(P[i]))
            print(f"path {i}: T {float(T):.5f} converged {bool(converged)} evaluations {int(evaluations)} "
                  f"violation {float(violation):.1e} wall {time.perf_counter() - t0:.0f}s", flush=True)


if __name__ == "__main__":
    main()
