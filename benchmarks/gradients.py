"""Gradients of the planner (totgc_jax/diff.py): accuracy against finite differences of re-solved
problems, cost relative to the forward solve, and a gradient-descent demo on via-points.

Two problem sizes (float64, the planner's default solver options):

* ``small``: the tests' shape, UR5 with its wrist locked (3 joints), 2 paths of 3 waypoints,
  2 intervals per segment, limits where velocity peak, velocity RMS and torque RMS bind;
* ``ur5``: the full UR5, 3 random paths of 4 waypoints, 4 intervals per segment, default limits.

For each: directional derivatives dT*/dW against central differences (step 1e-3 rad), dT*/d(limit)
for every limit array whose gradient is not zero (relative step 1e-3), dT*/d(payload mass)
(``small``), knot-trajectory gradients for random cotangents (step 1e-4 rad; outputs the active
set does not determine are NaN and counted), timings (first call = trace + compile + run; steady
state = median of repeats): forward solve, the T* gradient, the trajectory VJP. Then: a solve
stopped after one outer iteration (NaN gradient and status), the float32 gradient against the
float64 one, optax Adam on the interior via-points of UR5 paths (endpoints fixed, every step
certified by ``tg.plan``), and with ``--exact-ad`` the central-difference second derivatives
against exact forward-over-reverse AD on the small problem (that compile takes minutes).

Run ``python benchmarks/gradients.py [--exact-ad]``; writes ``results/gradients.md`` and
``results/gradients.json`` next to this file.
"""
from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np
import jax
import jax.numpy as jnp
import optax

import totgc_jax as tg
from totgc_jax import diff, planner
from totgc_jax.problem import nlp
from totgc_jax.problem.grid import Grid

RESULTS = Path(__file__).parent / "results"
JOINTS3 = ("shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint")


def case(name):
    if name == "small":
        robot = tg.load_robot("ur5", joints=JOINTS3)
        limits = tg.Limits.default(robot, acceleration=20.0, torque_rms={"whole": 0.25, "2.0": 0.35})
        W = np.random.default_rng(7).uniform(-1.5, 1.5, size=(2, 3, robot.n))
        return robot, limits, W, 2
    robot = tg.load_robot("ur5")
    limits = tg.Limits.default(robot)
    W = np.random.default_rng(11).uniform(-1.5, 1.5, size=(3, 4, robot.n))
    return robot, limits, W, 4


def timed(fn, repeats=3):
    t = time.perf_counter()
    out = jax.block_until_ready(fn())
    first = time.perf_counter() - t
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - t)
    return out, first, float(np.median(times))


def rel(a, b):
    return float(np.abs(a - b) / max(np.abs(b), 1e-12))


def limit_leaves(L):
    out = {"velocity_peak": L.velocity_peak, "acceleration_peak": L.acceleration_peak, "torque_peak": L.torque_peak,
           "position_lower": L.position_lower, "position_upper": L.position_upper}
    for kind in ("velocity", "torque"):
        for k, v in getattr(L, f"{kind}_rms").items():
            out[f"{kind}_rms[{k}]"] = v
    return out


def set_leaf(L, name, value):
    L = jax.tree_util.tree_map(np.array, L)
    if "[" in name:
        kind, key = name[:-1].split("[")
        getattr(L, kind)[key][...] = value
    else:
        getattr(L, name)[...] = value
    return L


def run_case(name, report):
    robot, limits, W, K = case(name)
    B, n = W.shape[0], robot.n
    grid = Grid.make(K, W.shape[1] - 1)
    layout = nlp.Layout(grid, n)
    res = {"robot": f"{robot.name} ({n} joints)", "paths": B, "waypoints": W.shape[1], "K": K, "x_size": layout.size}
    with jax.enable_x64(True):
        Wj = jnp.asarray(W)
        T_of = lambda W, L=limits, R=robot: np.asarray(diff.optimal_time(R, L, jnp.asarray(W), K))
        solve = lambda: planner._solve_batch(robot, limits, Wj, grid, diff.GRADIENT_OPTIONS, True)
        sol, res["solve_first_s"], res["solve_s"] = timed(solve)
        res["m_constraints"] = int(sol.multipliers.shape[1])
        vg = jax.value_and_grad(lambda W, L: jnp.sum(tg.plan(robot, L, W, K).T), argnums=(0, 1))
        (T, (gW, gL)), res["value_and_grad_first_s"], res["value_and_grad_s"] = timed(lambda: vg(Wj, limits))
        kkt = lambda: diff._kkt_point(layout, False, sol, robot, limits, Wj)
        _, _, res["envelope_s"] = timed(kkt)
        p = diff.plan(robot, limits, Wj, K)
        res["status"] = [diff.status_name(s) for s in np.asarray(p.status)]
        res["kkt_residual"] = np.asarray(p.kkt_residual).tolist()
        res["active"] = np.asarray(p.diagnostics.active).tolist()
        res["weakly_active"] = np.asarray(p.diagnostics.weakly_active).tolist()
        gW = np.asarray(gW)

        # dT*/dW against central differences
        rng = np.random.default_rng(1)
        errs = []
        for _ in range(4):
            V = rng.normal(size=W.shape)
            fd = (T_of(W + 1e-3 * V) - T_of(W - 1e-3 * V)) / 2e-3
            an = np.einsum("bij,bij->b", gW, V)
            errs += [rel(a, f) for a, f in zip(an, fd)]
        res["dT_dW_rel_err"] = {"max": max(errs), "median": float(np.median(errs)), "count": len(errs)}

        # dT*/d(limit) for every binding limit array (the limit scaled by 1 +- 1e-3)
        res["dT_dlimit"] = {}
        grads = limit_leaves(gL)
        for leaf, value in limit_leaves(limits).items():
            g = np.asarray(grads[leaf])
            if np.abs(g).max() < 1e-6:
                continue
            value = np.asarray(value)
            fd = (T_of(W, set_leaf(limits, leaf, value * 1.001)).sum()
                  - T_of(W, set_leaf(limits, leaf, value * 0.999)).sum()) / 2e-3
            an = float(np.dot(g, value))
            res["dT_dlimit"][leaf] = {"gradient": an, "fd": float(fd), "rel_err": rel(an, fd)}

        # payload: dT*/d(mass of the last body)
        if name == "small":
            def with_mass(m):
                mass = np.array(robot.mass)
                mass[-1] = m
                return dataclasses.replace(robot, mass=mass)

            m0 = float(robot.mass[-1])
            g_rob = jax.grad(lambda R: jnp.sum(tg.plan(R, limits, Wj, K).T))(robot)
            an = float(np.asarray(g_rob.mass)[-1])
            fd = (T_of(W, R=with_mass(m0 * 1.001)).sum() - T_of(W, R=with_mass(m0 * 0.999)).sum()) / (2e-3 * m0)
            res["dT_dpayload_mass"] = {"body": robot.joint_names[-1], "mass_kg": m0, "gradient": an, "fd": float(fd),
                                       "rel_err": rel(an, fd)}

        # trajectory VJP against central differences (strict mode: undetermined outputs are NaN)
        def outputs(W, free="nan"):
            tr = tg.plan(robot, limits, W, K).get_trajectory(free)
            return tr.t, tr.q, tr.qd, tr.tau

        (out, vjp), res["trajectory_fwd_first_s"], res["trajectory_fwd_s"] = timed(lambda: jax.vjp(outputs, Wj), 1)
        _, vjp_hold = jax.vjp(lambda W: outputs(W, "hold"), Wj)
        C = [rng.normal(size=o.shape) for o in out]
        cot = tuple(jnp.asarray(c) for c in C)
        _, res["trajectory_bwd_first_s"], res["trajectory_bwd_s"] = timed(lambda: vjp(cot)[0], 2)
        res["free_directions"] = np.asarray(p.free_directions()).tolist()
        V = rng.normal(size=W.shape)
        steps = (1e-3, 1e-4)
        fd_sol = {eps: [diff.solve_differentiable(robot, limits, Wj + s * eps * V, K) for s in (1, -1)]
                  for eps in steps}
        traj = {"determined": 0, "undetermined": 0}
        errs = {eps: [] for eps in steps}
        hold = []
        for k, key in enumerate(["t", "q", "qd", "tau"]):
            for j in ([None] if key == "t" else range(n)):
                mask = np.ones_like(C[k]) if j is None else np.broadcast_to(np.arange(n) == j, C[k].shape)
                c = tuple(jnp.asarray(C[k] * mask) if i == k else jnp.zeros_like(o) for i, o in enumerate(out))
                an = np.einsum("bij,bij->b", np.asarray(vjp(c)[0]), V)
                ah = np.einsum("bij,bij->b", np.asarray(vjp_hold(c)[0]), V)
                fd = {}
                for eps, (plus, minus) in fd_sol.items():
                    d = (np.asarray(getattr(plus, key)) - np.asarray(getattr(minus, key))) / (2 * eps)
                    fd[eps] = np.sum((C[k] * mask * d).reshape(B, -1), axis=1)
                for b in range(B):
                    if np.isnan(an[b]):
                        traj["undetermined"] += 1
                        hold.append(rel(ah[b], fd[steps[0]][b]))
                    else:
                        traj["determined"] += 1
                        for eps in steps:
                            errs[eps].append(rel(an[b], fd[eps][b]))
        for eps in steps:
            e = errs[eps]
            traj[f"determined_rel_err_step_{eps:g}"] = {"max": max(e), "median": float(np.median(e))} if e else None
        best = [min(a, b) for a, b in zip(errs[steps[0]], errs[steps[1]])]
        traj["determined_rel_err_better_step"] = {"max": max(best), "median": float(np.median(best))} if best else None
        traj["hold_vs_fd_on_undetermined"] = {"median": float(np.median(hold)), "max": float(np.max(hold))} if hold else None
        res["trajectory"] = traj
    report[name] = res
    print(name, json.dumps(res, indent=1), flush=True)
    return robot, limits, W, K


def unconverged(report):
    robot, limits, W, K = case("small")
    with jax.enable_x64(True):
        seen = {}

        def f(W):
            p = tg.plan(robot, limits, W, K, options=diff.GRADIENT_OPTIONS._replace(outer_iterations=1))
            seen["status"] = p.status
            return jnp.sum(p.T)

        g = np.asarray(jax.grad(f)(jnp.asarray(W)))
    report["unconverged"] = {"options": "diff.GRADIENT_OPTIONS with outer_iterations=1",
                             "status": [diff.status_name(s) for s in np.asarray(seen["status"])],
                             "gradient_all_nan": bool(np.isnan(g).all())}


def float32(report):
    robot, limits, W, K = case("small")
    f = lambda W: jnp.sum(tg.plan(robot, limits, W, K).T)
    g32 = np.asarray(jax.grad(f)(jnp.asarray(W, jnp.float32)))  # x64 off: the solve runs in float32
    with jax.enable_x64(True):
        g64 = np.asarray(jax.grad(f)(jnp.asarray(W)))
    report["float32"] = {"max_abs_diff_over_max_abs": float(np.abs(g32 - g64).max() / np.abs(g64).max())}


def exact_ad(report):
    robot, limits, W, K = case("small")
    with jax.enable_x64(True):
        p = diff.plan(robot, limits, jnp.asarray(W), K)
        sol, Wj = p._sol(), jnp.asarray(W)
        lay = nlp.Layout(Grid.make(K, W.shape[1] - 1), robot.n)
        t = time.perf_counter()
        ad = jax.block_until_ready(diff._derivatives_ad(lay, False, sol, Wj, limits, robot))
        t_ad = time.perf_counter() - t
        fd = diff._derivatives_fd(lay, False, sol, Wj, limits, robot)
        errs = {k: float(np.abs(np.asarray(a) - np.asarray(b)).max() / np.abs(np.asarray(a)).max())
                for k, a, b in zip(["H", "L_theta_x", "J", "Y_x", "Y_W"], ad, fd)}

        def outputs(W, hessian):
            tr = tg.plan(robot, limits, W, K).get_trajectory("nan", hessian)
            return tr.t, tr.q

        g = {}
        for h in ("fd", "ad"):
            out, vjp = jax.vjp(lambda W: outputs(W, h), Wj)
            g[h] = np.asarray(vjp((jnp.ones_like(out[0]), jnp.ones_like(out[1])))[0])
    report["exact_ad"] = {"first_call_s": t_ad, "max_rel_diff": errs,
                          "trajectory_gradient_max_rel_diff": float(np.nanmax(np.abs(g["fd"] - g["ad"]))
                                                                    / np.nanmax(np.abs(g["ad"])))}


def descent(report, steps=10):
    """Adam on the interior waypoints of the ur5 case's paths, endpoints fixed; each step certified.

    A path whose gradient is not certified (status not ok: NaN gradient) is not updated by it:
    it goes back half way to its last certified point instead."""
    robot, limits, W, K = case("ur5")
    opt = optax.adam(0.03)
    via = jnp.asarray(W[:, 1:-1])
    last_ok = via
    state = opt.init(via)
    hist, rejected = [], 0
    with jax.enable_x64(True):
        def f(v):
            p = tg.plan(robot, limits, jnp.concatenate([W[:, :1], v, W[:, -1:]], axis=1), K)
            return jnp.sum(p.T), p.status

        for step in range(steps + 1):
            W_now = np.concatenate([W[:, :1], np.asarray(via), W[:, -1:]], axis=1)
            cert = tg.plan(robot, limits, W_now, K)
            hist.append({"step": step, "T_certified": cert.T.tolist(), "status": cert.status})
            if step == steps:
                break
            (T, status), g = jax.value_and_grad(f, has_aux=True)(via)
            ok = np.asarray(status) == diff.OK
            hist[-1]["gradient_status"] = [diff.status_name(c) for c in np.asarray(status)]
            rejected += int((~ok).sum())
            mask = jnp.asarray(ok)[:, None, None]
            updates, state = opt.update(jnp.where(mask, g, 0.0), state)
            last_ok = jnp.where(mask, via, last_ok)
            via = jnp.where(mask, optax.apply_updates(via, updates), 0.5 * (via + last_ok))
    T0, T1 = sum(hist[0]["T_certified"]), sum(hist[-1]["T_certified"])
    report["descent"] = {"optimizer": "optax.adam(0.03) on the interior waypoints, endpoints fixed",
                         "steps": steps, "all_certified": all(s == "certified" for h in hist for s in h["status"]),
                         "uncertified_gradients": rejected,
                         "T_sum_first": T0, "T_sum_last": T1, "decrease": 1 - T1 / T0,
                         "monotone": all(sum(a["T_certified"]) > sum(b["T_certified"]) for a, b in zip(hist, hist[1:])),
                         "history": hist}


def markdown(report) -> str:
    r = report
    lines = ["# Gradients of the planner: accuracy against finite differences, cost", "",
             f"- command: `python benchmarks/gradients.py{' --exact-ad' if 'exact_ad' in r else ''}`",
             f"- date (UTC): {r['date']}",
             f"- machine: {os.cpu_count()} cores; {platform.platform()}; load average at start {r['load']} "
             "(other jobs shared the CPUs: timings are noisy, compare within one run)",
             f"- versions: python {platform.python_version()}, jax {jax.__version__}, totgc_jax {tg.__version__}",
             f"- total runtime: {r['runtime_s']:.0f} s", "",
             "Method: `totgc_jax/diff.py`. dT*/dtheta by the envelope theorem at the converged solve "
             "(sum(d0) lam . dg/dtheta at fixed scaling); knot trajectory by the implicit function theorem on "
             "the active-set KKT system (second derivatives by central differences of exact gradients). "
             "Finite differences: central, re-solving the problem from scratch (default solver options), step "
             "1e-3 rad (T*), relative 1e-3 (limits, mass), 1e-4 rad (trajectory). All float64.", "",
             "## Accuracy", "",
             "| quantity | small | ur5 |", "|---|---|---|"]
    s, u = r["small"], r["ur5"]
    lines.append(f"| problem | {s['robot']}, {s['paths']} paths x {s['waypoints']} waypoints, K={s['K']}, "
                 f"x {s['x_size']}, {s['m_constraints']} constraints | {u['robot']}, {u['paths']} paths x "
                 f"{u['waypoints']} waypoints, K={u['K']}, x {u['x_size']}, {u['m_constraints']} constraints |")
    lines.append(f"| status, KKT residual | {s['status']}, max {max(s['kkt_residual']):.1e} | {u['status']}, "
                 f"max {max(u['kkt_residual']):.1e} |")
    lines.append(f"| dT*/dW, directional, rel. error | max {s['dT_dW_rel_err']['max']:.1e}, median "
                 f"{s['dT_dW_rel_err']['median']:.1e} ({s['dT_dW_rel_err']['count']}) | max "
                 f"{u['dT_dW_rel_err']['max']:.1e}, median {u['dT_dW_rel_err']['median']:.1e} "
                 f"({u['dT_dW_rel_err']['count']}) |")
    keys = sorted(set(s["dT_dlimit"]) | set(u["dT_dlimit"]))
    for k in keys:
        cell = lambda c: (f"{c['dT_dlimit'][k]['rel_err']:.1e} (dT*/dlog L = {c['dT_dlimit'][k]['gradient']:.4f} s)"
                          if k in c["dT_dlimit"] else "does not bind")
        lines.append(f"| dT*/d({k}), rel. error | {cell(s)} | {cell(u)} |")
    if "dT_dpayload_mass" in s:
        pm = s["dT_dpayload_mass"]
        lines.append(f"| dT*/d(mass of {pm['body']} body), rel. error | {pm['rel_err']:.1e} "
                     f"({pm['gradient']:.3e} s/kg) | - |")
    for c in (s, u):
        t = c["trajectory"]
        e3, e4, eb = (t["determined_rel_err_step_0.001"], t["determined_rel_err_step_0.0001"],
                      t["determined_rel_err_better_step"])
        c["_traj"] = (f"{t['determined']} determined: max {e3['max']:.1e} (step 1e-3), {e4['max']:.1e} (step 1e-4), "
                      f"{eb['max']:.1e} (the better step per output); {t['undetermined']} NaN "
                      f"(free directions per path {c['free_directions']})")
    lines.append(f"| knot t, q, qd, tau, one cotangent per output and joint, rel. error | {s['_traj']} | "
                 f"{u['_traj']} |")
    hu = u["trajectory"]["hold_vs_fd_on_undetermined"]
    lines += ["", "Trajectory FD: the re-solve is accurate to the solver's tolerance, so a 1e-4 step is noisy on the "
              "larger problem and a 1e-3 step meets the curvature of the knot outputs on the smaller one; both are "
              "shown. The outputs marked NaN depend on a direction in which the optimum is not unique: there the "
              "re-solved planner follows no derivative (`free=\"hold\"` against FD on them: median relative "
              f"difference {hu['median']:.2f}, max {hu['max']:.1f} on ur5)." if hu else ""]
    lines += ["", "## Cost (steady state, median of repeats; first call in brackets)", "",
              "| | small | ur5 |", "|---|---|---|"]
    for key, label in [("solve_s", "forward solve (`_solve_batch`)"),
                       ("envelope_s", "T* gradient: the KKT point / envelope pass"),
                       ("value_and_grad_s", "`jax.value_and_grad` of sum T* (solve + gradient)"),
                       ("trajectory_fwd_s", "trajectory VJP: forward (KKT matrix by differences, eigh)"),
                       ("trajectory_bwd_s", "trajectory VJP: one backward")]:
        first = key.replace("_s", "_first_s")
        fmt = lambda c: f"{c[key]:.3f} s" + (f" [{c[first]:.1f} s]" if first in c else "")
        lines.append(f"| {label} | {fmt(s)} | {fmt(u)} |")
    for c in (s, u):
        c["_ratio"] = (f"{c['envelope_s'] / c['solve_s']:.2f}x (T*); "
                       f"{(c['trajectory_fwd_s'] + c['trajectory_bwd_s']) / c['solve_s']:.2f}x (trajectory)")
    lines.append(f"| backward / forward solve | {s['_ratio']} | {u['_ratio']} |")
    lines += ["", "## Checks", ""]
    uc = r["unconverged"]
    lines.append(f"- Unconverged solve ({uc['options']}, small): status {uc['status']}, gradient all NaN: "
                 f"{uc['gradient_all_nan']}.")
    lines.append(f"- float32 (x64 off, the solve in float32) against float64, small: max |g32 - g64| / max |g64| = "
                 f"{r['float32']['max_abs_diff_over_max_abs']:.1e}.")
    if "exact_ad" in r:
        e = r["exact_ad"]
        lines.append("- Second derivatives and output Jacobians by central differences against exact AD (small): "
                     + ", ".join(f"{k} {v:.1e}" for k, v in e["max_rel_diff"].items())
                     + " (max |difference| / max |exact| per matrix); trajectory gradient "
                     f"{e['trajectory_gradient_max_rel_diff']:.1e}. The exact program's first call took "
                     f"{e['first_call_s']:.0f} s (compilation). J holds every constraint row, active or not; a row "
                     "that jumps where the state crosses a switch (a vertex row, from the interval's end position to "
                     "its start, as the parabola's vertex leaves the interval through its end) has a meaningless "
                     "central difference there; the gradients use the active rows only.")
    d = r["descent"]
    lines += ["", "## Gradient descent on via-points (ur5 case)", "",
              f"{d['optimizer']}, {d['steps']} steps; every step certified by `tg.plan`: {d['all_certified']}; "
              f"sum of T* over the {len(d['history'][0]['T_certified'])} paths {d['T_sum_first']:.4f} s -> "
              f"{d['T_sum_last']:.4f} s ({100 * d['decrease']:.1f}% lower, monotone: {d['monotone']}); "
              f"{d['uncertified_gradients']} path-steps had an uncertified gradient (status not ok: the path went "
              "back half way to its last certified point instead).", "",
              "| step | T* certified (s) | gradient status |", "|---:|---|---|"]
    for h in d["history"]:
        lines.append(f"| {h['step']} | {', '.join(f'{t:.4f}' for t in h['T_certified'])} | "
                     f"{', '.join(h.get('gradient_status', []))} |")
    for c in (s, u):
        c.pop("_traj"), c.pop("_ratio")
    return "\n".join(lines) + "\n"


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--exact-ad", action="store_true", help="compare with exact AD second derivatives (slow compile)")
    ap.add_argument("--steps", type=int, default=10)
    ap.add_argument("--markdown-only", action="store_true", help="rewrite results/gradients.md from the json")
    args = ap.parse_args()
    if args.markdown_only:
        (RESULTS / "gradients.md").write_text(markdown(json.loads((RESULTS / "gradients.json").read_text())))
        return
    t0 = time.time()
    report = {"date": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M:%S"),
              "load": ", ".join(f"{x:.2f}" for x in os.getloadavg()), "argv": sys.argv[1:]}
    run_case("small", report)
    run_case("ur5", report)
    unconverged(report)
    float32(report)
    descent(report, args.steps)

    def save():
        report["runtime_s"] = time.time() - t0
        RESULTS.mkdir(exist_ok=True)
        (RESULTS / "gradients.json").write_text(json.dumps(report, indent=1))
        (RESULTS / "gradients.md").write_text(markdown(report))

    save()
    if args.exact_ad:
        exact_ad(report)
        save()
    print(markdown(report))


if __name__ == "__main__":
    main()
