"""Limits of a real cell: a payload per segment and a tool-speed limit, on package-sorting ur5 paths.

    python benchmarks/cell_limits.py --paths 20 --intervals 10

``--paths`` paths of 4 waypoints, home -> pick -> place -> home (the pick and place poses drawn at
random on either side of the robot, the tool pointing down), under the demo's limits
(``totgc_jax/data/package_sorting_ur5_limits.json``). A package of ``--mass`` kg (centre of mass
0.1 m below the tool flange, the inertia of a 0.35 m cube) rides on segment 2, from the pick to the
place. One batched ``tg.plan`` call per configuration:

(a) planned empty, then certified carrying the package: how many paths break a torque peak or RMS
    limit, by how much;
(b) planned with the package: certified, and T against (a);
(c) planned with the package and a tool-speed limit (``--tool-speed`` m/s, the package's centre) on
    the carrying segment: certified, T against (b); TOPP-RA's joint-space plan (velocity,
    acceleration and torque peaks, planned empty) measured against the same tool limit;
(d) dT*/d(mass) of (b) by the envelope theorem (``jax.jvp`` of ``tg.plan(...).T``) against central
    differences of re-solved problems (mass +- ``--fd-step`` kg).

Writes benchmarks/results/cell_limits.{md,json} and cell_limits.png.
"""
from __future__ import annotations

import argparse
import datetime
import json
import sys
import time
from importlib import resources
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from planner_vs_ipopt import machine, versions  # noqa: E402

import totgc_jax as tg  # noqa: E402
from totgc_jax.certify import TOLERANCE  # noqa: E402
from totgc_jax.cli import DEMO_LIMITS  # noqa: E402

RESULTS = Path(__file__).parent / "results"
HOME = np.array([0.0, -1.57, 1.57, -1.57, -1.57, 0.0])


def package_paths(count: int, seed: int) -> np.ndarray:
    """(count, 4, 6): home -> pick -> place -> home; the pick on one side, the place on the other."""
    rng = np.random.default_rng(seed)
    P = np.empty((count, 4, 6))

    def pose(pan):
        lift = rng.uniform(-1.7, -0.9)
        elbow = rng.uniform(1.0, 2.0)
        return np.array([pan, lift, elbow, -np.pi / 2 - lift - elbow + rng.uniform(-0.2, 0.2), -np.pi / 2,
                         rng.uniform(-1.5, 1.5)])

    for i in range(count):
        home = HOME + rng.uniform(-0.2, 0.2, 6)
        P[i] = [home, pose(rng.uniform(0.8, 2.2)), pose(rng.uniform(-2.2, -0.8)), home]
    return P


def torque_ratio(cert) -> tuple[float, str]:
    """Worst torque ratio (peak or RMS) and its name."""
    key = max((k for k in cert.ratios if k.startswith("torque")), key=lambda k: cert.ratios[k].max())
    return float(cert.ratios[key].max()), key


def quantiles(x) -> dict:
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    if not len(x):
        return dict(count=0)
    q = np.quantile(x, [0.0, 0.5, 1.0])
    return dict(count=int(len(x)), min=q[0], median=q[1], max=q[2], mean=float(x.mean()))


def fmt(d: dict, digits: int = 3) -> str:
    if not d.get("count"):
        return "-"
    return f"median {d['median']:.{digits}f}, range {d['min']:.{digits}f}-{d['max']:.{digits}f} ({d['count']} paths)"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--paths", type=int, default=20)
    ap.add_argument("--intervals", type=int, default=10)
    ap.add_argument("--mass", type=float, default=3.0)
    ap.add_argument("--tool-speed", type=float, default=0.5)
    ap.add_argument("--fd-step", type=float, default=0.1)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--report-only", action="store_true",
                    help="rewrite the .md and .png from the saved cell_limits.json (no planning)")
    args = ap.parse_args(argv)
    if args.report_only:
        saved = json.loads((RESULTS / "cell_limits.json").read_text())
        report(saved["rows"], saved["meta"], argparse.Namespace(**saved["args"]))
        return 0
    import jax
    import jax.numpy as jnp

    from totgc_jax.baselines.toppra import ToppraError, plan_toppra

    tg.enable_compilation_cache()
    start = time.perf_counter()
    load0 = machine()
    robot = tg.load_robot("ur5")
    with resources.as_file(resources.files("totgc_jax") / "data" / DEMO_LIMITS) as p:
        limits = tg.Limits.from_json(p)
    P = package_paths(args.paths, args.seed)
    com, side = (0.0, 0.0, 0.1), 0.35
    box = lambda m: tg.Payload(m, com=com, inertia=np.eye(3) * args.mass * side**2 / 6)
    payload = [None, box(args.mass), None]
    tool = limits.with_tool_speed([None, args.tool_speed, None], point=com)
    K = args.intervals
    seconds = {}

    def timed(name, fn, *a, **kw):
        t0 = time.perf_counter()
        out = fn(*a, **kw)
        seconds[name] = time.perf_counter() - t0
        print(f"{name}: {seconds[name]:.0f} s", flush=True)
        return out

    empty = timed("plan empty", tg.plan, robot, limits, P, K)
    loaded = timed("plan with payload", tg.plan, robot, limits, P, K, payload=payload)
    slow = timed("plan with payload and tool speed", tg.plan, robot, tool, P, K, payload=payload)
    rows = []
    t0 = time.perf_counter()
    for i, W in enumerate(P):
        row = dict(path=i, T_empty=empty[i].T, status_empty=empty[i].status, T_payload=loaded[i].T,
                   status_payload=loaded[i].status, T_tool=slow[i].T, status_tool=slow[i].status,
                   tool_ratio=slow[i].certificate.tool_speed if slow[i].certificate else float("nan"))
        if empty[i].trajectory is not None:
            c = tg.certify(robot, limits, W, empty[i].trajectory, payload=payload)
            row["empty_carrying_torque_ratio"], row["empty_carrying_worst"] = torque_ratio(c)
            row["empty_carrying_certified"] = c.certified
            row["empty_unlimited_tool_ratio"] = tg.certify(robot, tool, W, empty[i].trajectory).tool_speed
        if loaded[i].trajectory is not None:
            row["payload_torque_ratio"] = torque_ratio(loaded[i].certificate)[0]
            row["payload_unlimited_tool_ratio"] = tg.certify(robot, tool, W, loaded[i].trajectory).tool_speed
        try:
            r = plan_toppra(robot, limits, W)
            ct = tg.certify(robot, tool, W, r.trajectory, payload=payload)
            row["toppra"] = dict(T=r.T, tool_ratio=ct.tool_speed, carrying_torque_ratio=torque_ratio(ct)[0])
        except ToppraError as e:
            row["toppra"] = dict(error=str(e))
        rows.append(row)
        print(f"path {i}: T empty {row['T_empty']:.3f} (carrying: torque x{row.get('empty_carrying_torque_ratio', np.nan):.3f}), "
              f"payload {row['T_payload']:.3f} {row['status_payload']}, tool {row['T_tool']:.3f} {row['status_tool']}, "
              f"TOPP-RA tool x{row['toppra'].get('tool_ratio', np.nan):.3f}", flush=True)
    seconds["certify and TOPP-RA"] = time.perf_counter() - t0

    # (d) dT*/d(mass): envelope theorem against re-solved central differences
    with jax.enable_x64(True):
        T_of = lambda m: tg.plan(robot, limits, jnp.asarray(P), K, payload=[None, box(m), None]).T
        m0 = jnp.asarray(args.mass)
        t0 = time.perf_counter()
        T0, dT = jax.jvp(T_of, (m0,), (jnp.ones_like(m0),))
        seconds["gradient (jvp, compile included)"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        h = args.fd_step
        Tp = np.array([loaded_path.T for loaded_path in tg.plan(robot, limits, P, K, payload=[None, box(args.mass + h), None]).paths])
        Tm = np.array([loaded_path.T for loaded_path in tg.plan(robot, limits, P, K, payload=[None, box(args.mass - h), None]).paths])
        seconds["finite differences (2 re-solves)"] = time.perf_counter() - t0
    for row, g, f in zip(rows, np.asarray(dT), (Tp - Tm) / (2 * h)):
        row["dT_dmass"], row["dT_dmass_fd"] = float(g), float(f)

    total = time.perf_counter() - start
    meta = dict(command="python benchmarks/cell_limits.py " + " ".join(sys.argv[1:] if argv is None else argv),
                date=datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M:%S"),
                machine=load0, versions=versions(), seconds=dict(seconds, total=total))
    report(rows, meta, args)
    return 0


#: below this |dT*/d(mass)| (s/kg) by finite differences the mass does not move T (no torque limit binds on
#: the carrying segment): the gradient is compared by its absolute difference there
FLAT = 1e-3


def report(rows, meta, args) -> None:
    """Summary, results files and figure from the per-path rows."""
    dT = np.array([r["dT_dmass"] for r in rows])
    fd = np.array([r["dT_dmass_fd"] for r in rows])
    moving = np.abs(fd) > FLAT
    rel = np.abs(dT - fd)[moving] / np.abs(fd)[moving]
    com, side, K = (0.0, 0.0, 0.1), 0.35, args.intervals
    seconds = {k: v for k, v in meta["seconds"].items() if k != "total"}
    total = meta["seconds"]["total"]
    ok = lambda key: sum(r[key] == "certified" for r in rows)
    viol = [r for r in rows if r.get("empty_carrying_torque_ratio", 0) > TOLERANCE]
    kinds = {}
    for r in viol:
        kinds[r["empty_carrying_worst"]] = kinds.get(r["empty_carrying_worst"], 0) + 1
    both = [r for r in rows if r["status_payload"] == "certified" and r["status_empty"] == "certified"]
    tool_ok = [r for r in rows if r["status_tool"] == "certified" and r["status_payload"] == "certified"]
    tr = [r["toppra"] for r in rows if "T" in r["toppra"]]
    S = dict(
        paths=len(rows), certified_empty=ok("status_empty"), certified_payload=ok("status_payload"),
        certified_tool=ok("status_tool"),
        empty_carrying_violates=len(viol), empty_carrying_torque_ratio=quantiles([r["empty_carrying_torque_ratio"] for r in viol]),
        empty_carrying_worst_kinds=kinds,
        T_payload_over_empty=quantiles([r["T_payload"] / r["T_empty"] for r in both]),
        T_tool_over_payload=quantiles([r["T_tool"] / r["T_payload"] for r in tool_ok]),
        tool_ratio_tool_plan=quantiles([r["tool_ratio"] for r in rows]),
        payload_plan_tool_ratio=quantiles([r.get("payload_unlimited_tool_ratio", np.nan) for r in rows]),
        toppra_solved=len(tr), toppra_over_tool=sum(t["tool_ratio"] > TOLERANCE for t in tr),
        toppra_tool_ratio=quantiles([t["tool_ratio"] for t in tr]),
        toppra_carrying_torque_over=sum(t["carrying_torque_ratio"] > TOLERANCE for t in tr),
        dT_dmass=quantiles(dT), dT_dmass_rel_error=quantiles(rel), dT_dmass_moving=int(moving.sum()),
        dT_dmass_abs_error_flat=quantiles(np.abs(dT - fd)[~moving]),
    )
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "cell_limits.json").write_text(json.dumps(dict(meta=meta, args=vars(args), summary=S, rows=rows),
                                                        indent=1, default=float))
    figure(rows, args)
    m = meta["machine"]
    lines = [
        f"# Limits of a real cell: a {args.mass:g} kg package on segment 2 and a {args.tool_speed:g} m/s tool-speed limit", "",
        f"- command: `{meta['command']}`", f"- date (UTC): {meta['date']}, commit {meta['versions']['commit']}",
        f"- machine: {m['cores']} cores, {m['cpu']}; load average at start {m['load_average'][0]:.1f}",
        f"- versions: {meta['versions']}", f"- total runtime: {total:.0f} s "
        f"({', '.join(f'{k} {v:.0f} s' for k, v in seconds.items())})", "",
        f"{S['paths']} ur5 paths home -> pick -> place -> home (4 waypoints, {K} intervals per segment), the demo's "
        f"limits (`totgc_jax/data/{DEMO_LIMITS}`); a {args.mass:g} kg package (centre of mass {com} m in tool0, "
        f"a {side} m cube's inertia) on segment 2; the tool-speed limit on the package's centre, on segment 2 only. "
        f"One batched `tg.plan` call per configuration; every figure by `tg.certify` (float64, 16 sub-steps per "
        f"interval); a ratio is the worst value over its limit, over {TOLERANCE} a violation.", "",
        "| | |", "|---|---|",
        f"| (a) planned empty: certified (empty) | {S['certified_empty']} / {S['paths']} |",
        f"| (a) planned empty, executed carrying: paths that break a torque limit | {S['empty_carrying_violates']} / {S['paths']} |",
        f"| (a) their worst torque ratio | {fmt(S['empty_carrying_torque_ratio'])} |",
        f"| (a) which torque limit is worst | {S['empty_carrying_worst_kinds']} |",
        f"| (b) planned with the package: certified | {S['certified_payload']} / {S['paths']} |",
        f"| (b) T (with the package) / T (empty) | {fmt(S['T_payload_over_empty'], 4)} |",
        f"| (b) its tool speed over {args.tool_speed:g} m/s on segment 2 (no tool limit) | {fmt(S['payload_plan_tool_ratio'])} |",
        f"| (c) with the package and the tool limit: certified | {S['certified_tool']} / {S['paths']} |",
        f"| (c) T (tool limit) / T (no tool limit, (b)) | {fmt(S['T_tool_over_payload'], 4)} |",
        f"| (c) its tool speed ratio | {fmt(S['tool_ratio_tool_plan'], 4)} |",
        f"| TOPP-RA (joint-space peaks, planned empty): over the tool limit | {S['toppra_over_tool']} / {S['toppra_solved']}; "
        f"ratio {fmt(S['toppra_tool_ratio'])} |",
        f"| TOPP-RA executed carrying: breaks a torque limit | {S['toppra_carrying_torque_over']} / {S['toppra_solved']} |",
        f"| (d) dT*/d(mass) of (b), s/kg | {fmt(S['dT_dmass'], 4)} |",
        f"| (d) paths where the mass moves T (\\|finite difference\\| > {FLAT:g} s/kg) | {S['dT_dmass_moving']} / {S['paths']} |",
        f"| (d) there: relative difference to central differences of re-solved problems (+-{args.fd_step:g} kg) | "
        f"{fmt(S['dT_dmass_rel_error'], 4)} |",
        f"| (d) elsewhere: absolute difference, s/kg | {fmt(S['dT_dmass_abs_error_flat'], 5)} |", "",
    ] + [f"- {note}" for note in meta.get("notes", [])] + ([""] if meta.get("notes") else []) + [
        "![T and ratios per path](cell_limits.png)", "",
        "Per path (s; torque ratio of the empty plan executed carrying; tool-speed ratios):", "",
        "| path | T empty | carrying: torque ratio | T payload | T payload + tool | tool ratio | TOPP-RA tool ratio | dT/dm | FD |",
        "|---|---|---|---|---|---|---|---|---|",
    ] + [f"| {r['path']} | {r['T_empty']:.3f} | {r.get('empty_carrying_torque_ratio', np.nan):.3f} | {r['T_payload']:.3f} "
         f"({r['status_payload']}) | {r['T_tool']:.3f} ({r['status_tool']}) | {r['tool_ratio']:.4f} | "
         f"{r['toppra'].get('tool_ratio', np.nan):.3f} | {r['dT_dmass']:.4f} | {r['dT_dmass_fd']:.4f} |" for r in rows] + [""]
    (RESULTS / "cell_limits.md").write_text("\n".join(lines))
    print((RESULTS / "cell_limits.md").read_text())




def figure(rows, args) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4))
    i = np.arange(len(rows))
    for key, label in (("T_empty", "planned empty"), ("T_payload", f"with the {args.mass:g} kg package"),
                       ("T_tool", f"with the package and {args.tool_speed:g} m/s")):
        a.plot(i, [r[key] for r in rows], "o-", ms=4, label=label)
    a.set_xlabel("path")
    a.set_ylabel("T [s]")
    a.set_title("optimal time")
    a.legend(fontsize=8, framealpha=0.8)
    b.plot(i, [r.get("empty_carrying_torque_ratio", np.nan) for r in rows], "o", label="planned empty, executed carrying: torque")
    b.plot(i, [r["toppra"].get("tool_ratio", np.nan) for r in rows], "s", label="TOPP-RA: tool speed")
    b.plot(i, [r["tool_ratio"] for r in rows], "^", label="TOTG-C with the tool limit: tool speed")
    b.axhline(TOLERANCE, color="k", lw=0.8, ls="--")
    b.set_xlabel("path")
    b.set_ylabel("worst value / limit")
    b.set_title("ratios to the limits")
    b.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(RESULTS / "cell_limits.png", dpi=100)


if __name__ == "__main__":
    raise SystemExit(main())
