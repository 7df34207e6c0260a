"""Probe: the peak-only problem on the full grid as an extra warm-start stage (as IPOPT's warm start does).

    python benchmarks/warm_start_probe.py 13 12 1

ur5, limit set B, the seeded paths of benchmarks/planner_vs_ipopt.py, 10 waypoints, 10 intervals per
segment, float64. The solve of planner._solve_batch with one more stage between the coarse peak-only
solve and the full problem: the peak-only problem on the full grid. Prints the solver's T (not yet
certified) per path; compare with T of benchmarks/results/planner_vs_ipopt_ur5_B.md. Results of
2026-12-17 in benchmarks/results/warm_start_probe.md.
"""
import sys, time
sys.path.insert(0, str(__import__("pathlib").Path(__file__).parent))
import numpy as np, jax, jax.numpy as jnp
import totgc_jax as tg
from planner_vs_ipopt import random_paths, limit_set
from totgc_jax.problem import nlp
from totgc_jax.problem.grid import Grid
from totgc_jax.solver import alm
robot = tg.load_robot("ur5"); limits = limit_set(robot, "B")
P = random_paths(robot, limits, "B", 20, 10, 0)
grid = Grid.make(10, 9); opts = alm.ALMOptions()

def run(layout, lim, Wp, d0, x0):
    f = lambda x: nlp.objective(layout, x, Wp, d0, lim)
    g = lambda x, temp: nlp.constraint_values(layout, x, Wp, d0, robot, lim, temp)
    return alm.solve(f, g, x0, opts)

@jax.jit
def one(Wp):
    d0 = nlp.initial_durations(Wp, limits)
    full = nlp.Layout(grid, robot.n); factor = grid.warm_start_factor()
    coarse = nlp.Layout(grid.coarsen(factor), robot.n); peak = limits.peak_only()
    r0 = run(coarse, peak, Wp, d0, jnp.zeros(coarse.size, Wp.dtype))
    durations, V, u = nlp.decode(coarse, r0.x, Wp, d0, peak)
    x1 = nlp.encode(full, durations, V, jnp.repeat(u, factor, axis=0), d0, peak)
    r1 = run(full, peak, Wp, d0, x1)  # peak-only on the full grid, as IPOPT's warm start
    durations, V, u = nlp.decode(full, r1.x, Wp, d0, peak)
    x0 = nlp.encode(full, durations, V, u, d0, limits)
    r = run(full, limits, Wp, d0, x0)
    return jnp.sum(nlp.decode(full, r.x, Wp, d0, limits)[0]), r.converged, r.inner_iterations, r.violation

with jax.enable_x64(True):
    for i in [int(a) for a in sys.argv[1:]]:
        t0 = time.perf_counter()
        T, c, n, v = one(jnp.asarray(P[i]))
        print(f"path {i}: T {float(T):.5f} converged {bool(c)} evaluations {int(n)} violation {float(v):.1e} wall {time.perf_counter()-t0:.0f}s", flush=True)
