"""The paper's Tables I and II, and TOPP-RA against TOTG-C across random paths (issue 5, item 2).

    python benchmarks/toppra_comparison.py --paths 100 --waypoints 9 --intervals 4

1. The package-sorting path of ``totgc demo`` (its tables: TOTG-C, TOTG-C with peak limits only
   (the paper's IKD-only), TOPP-RA, TOPP-RA with peaks reduced by bisection), captured from the
   demo itself.
2. ``--paths`` random ur5 paths under the demo's limits (waypoints resampled until the pose can be
   held within 80% of the whole-trajectory torque RMS limit): TOTG-C with all limits and with peak
   limits only, in one batched ``tg.plan`` call each (the peak-only problem keeps the RMS structure,
   so the compiled solver is shared); TOPP-RA and reduced-peak TOPP-RA per path. Every trajectory is
   measured by the same float64 certifier on 16 sub-steps per interval, so TOPP-RA's violations
   between its gridpoints count. Writes benchmarks/results/toppra_comparison.{md,json}.
"""
from __future__ import annotations

import argparse
import contextlib
import datetime
import io
import json
import sys
import tempfile
import time
from importlib import resources
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from planner_vs_ipopt import machine, random_paths, versions  # noqa: E402

import totgc_jax as tg  # noqa: E402
from totgc_jax.baselines.toppra import ToppraError, plan_toppra, reduced_peak_toppra, rms_ratio  # noqa: E402
from totgc_jax.certify import TOLERANCE  # noqa: E402
from totgc_jax.cli import DEMO_LIMITS, main as cli_main  # noqa: E402

RESULTS = Path(__file__).parent / "results"
PEAKS = ("velocity", "acceleration", "torque")


def demo_tables(out: Path) -> str:
    """The demo's printed tables (its own run, default options)."""
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = cli_main(["demo", "--out", str(out)])
    if rc != 0:
        raise RuntimeError(f"totgc demo exited with {rc}:\n{buf.getvalue()}")
    return buf.getvalue()


def quantiles(x) -> dict:
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    if not len(x):
        return dict(count=0)
    q = np.quantile(x, [0.0, 0.1, 0.5, 0.9, 1.0])
    return dict(count=int(len(x)), min=q[0], p10=q[1], median=q[2], p90=q[3], max=q[4])


def fmt(d: dict, digits: int = 3) -> str:
    if not d.get("count"):
        return "-"
    return (f"median {d['median']:.{digits}f} (10-90%: {d['p10']:.{digits}f}-{d['p90']:.{digits}f}; "
            f"range {d['min']:.{digits}f}-{d['max']:.{digits}f}; {d['count']} paths)")


def random_comparison(robot, limits, P: np.ndarray, K: int) -> dict:
    t0 = time.perf_counter()
    full = tg.plan(robot, limits, P, K, progress=True)
    t_full = time.perf_counter() - t0
    t0 = time.perf_counter()
    peak = tg.plan(robot, limits.peak_only(keep_structure=True), P, K, progress=True)
    t_peak = time.perf_counter() - t0
    rows = []
    t0 = time.perf_counter()
    for i, W in enumerate(P):
        row = dict(path=i, T=full[i].T, status=full[i].status, T_peak_only=peak[i].T, peak_only_status=peak[i].status,
                   peak_only_rms_ratio=rms_ratio(tg.certify(robot, limits, W, peak[i].trajectory))
                   if peak[i].trajectory is not None else float("nan"))
        for key, fn in (("toppra", plan_toppra), ("toppra_reduced", reduced_peak_toppra)):
            try:
                r = fn(robot, limits, W)
            except ToppraError as e:
                row[key] = dict(error=str(e))
                print(f"path {i}: {key} failed: {e}", flush=True)
                continue
            ratios = r.certificate.ratios
            row[key] = dict(T=r.T, scale=r.scale, solves=r.solves, rms_ratio=rms_ratio(r.certificate),
                            rms_worst=max((k for k in ratios if " rms " in k), key=lambda k: ratios[k].max()),
                            peak_ratio=max(float(ratios[k].max()) for k in PEAKS))
        rows.append(row)
        print(f"path {i}: T {row['T']:.3f} ({row['status']}), peak-only {row['T_peak_only']:.3f}, TOPP-RA "
              f"{row['toppra'].get('T', float('nan')):.3f} rms x{row['toppra'].get('rms_ratio', float('nan')):.3f}, "
              f"reduced {row['toppra_reduced'].get('T', float('nan')):.3f}", flush=True)
    return dict(rows=rows, seconds=dict(totgc=t_full, totgc_peak_only=t_peak, toppra_both=time.perf_counter() - t0))


def summary(rows) -> dict:
    ok = [r for r in rows if r["status"] == "certified"]
    tr = [r["toppra"] for r in rows if "T" in r["toppra"]]
    viol = [t["rms_ratio"] for t in tr if t["rms_ratio"] > TOLERANCE]
    worst_kinds = {}
    for t in tr:
        if t["rms_ratio"] > TOLERANCE:
            worst_kinds[t["rms_worst"]] = worst_kinds.get(t["rms_worst"], 0) + 1
    return dict(
        paths=len(rows), totgc_certified=len(ok),
        totgc_statuses={s: sum(r["status"] == s for r in rows) for s in {r["status"] for r in rows}},
        toppra_solved=len(tr), toppra_violates_rms=len(viol), toppra_rms_ratio_violating=quantiles(viol),
        toppra_rms_worst_kinds=worst_kinds,
        toppra_peak_over_tolerance=sum(t["peak_ratio"] > TOLERANCE for t in tr),
        toppra_peak_ratio=quantiles([t["peak_ratio"] for t in tr]),
        peak_only_violates_rms=sum(r["peak_only_rms_ratio"] > TOLERANCE for r in rows),
        T_over_peak_only=quantiles([r["T"] / r["T_peak_only"] for r in ok]),
        T_over_toppra=quantiles([r["T"] / r["toppra"]["T"] for r in ok if "T" in r["toppra"]]),
        reduced_toppra_over_T=quantiles([r["toppra_reduced"]["T"] / r["T"] for r in ok if "T" in r["toppra_reduced"]]),
        reduced_scale=quantiles([r["toppra_reduced"]["scale"] for r in rows if "T" in r["toppra_reduced"]]),
        toppra_errors=[(r["path"], k, r[k]["error"]) for r in rows for k in ("toppra", "toppra_reduced")
                       if "error" in r[k]],
    )


def write(args, tables: str, comp: dict, S: dict, seconds: float) -> None:
    meta = dict(command="python benchmarks/toppra_comparison.py " + " ".join(sys.argv[1:]),
                date=datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M:%S"),
                machine=machine(), versions=versions(), seconds=seconds)
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "toppra_comparison.json").write_text(json.dumps(
        dict(meta=meta, args=vars(args), summary=S, random=comp, demo_tables=tables), indent=1, default=float))
    m = meta["machine"]
    lines = [
        f"# TOTG-C against TOPP-RA: the paper's Tables I and II, and {S['paths']} random paths", "",
        f"- command: `{meta['command']}`", f"- date (UTC): {meta['date']}",
        f"- machine: {m['cores']} cores, {m['cpu']}; load at start {m['load_average'][0]:.1f}",
        f"- versions: {meta['versions']}", f"- total runtime: {seconds:.0f} s", "",
        "## Tables I and II: the package-sorting path (`totgc demo`, its printed output)", "",
        "'TOTG-C peak only' is the paper's IKD-only TOTG-C (peak limits, no continuous limit).", "",
        "```", tables.strip(), "```", "",
        f"## {S['paths']} random ur5 paths, {args.waypoints} waypoints, {args.intervals} intervals per segment, "
        f"the demo's limits (`totgc_jax/data/{DEMO_LIMITS}`)", "",
        "Every trajectory measured by `tg.certify` (float64, 16 sub-steps per interval). A ratio is the worst "
        f"value over its limit; over {TOLERANCE} is a violation.", "",
        "| | |", "|---|---|",
        f"| TOTG-C certified | {S['totgc_certified']} / {S['paths']} ({S['totgc_statuses']}) |",
        f"| TOPP-RA: paths that violate a continuous (RMS) limit | {S['toppra_violates_rms']} / {S['toppra_solved']} |",
        f"| TOPP-RA: worst RMS ratio on those | {fmt(S['toppra_rms_ratio_violating'])} |",
        f"| TOPP-RA: which RMS limit is worst | {S['toppra_rms_worst_kinds']} |",
        f"| TOPP-RA: peak ratio (velocity, acceleration, torque) between its gridpoints | "
        f"{fmt(S['toppra_peak_ratio'], 4)}; over tolerance on {S['toppra_peak_over_tolerance']} paths |",
        f"| TOTG-C peak only: paths that violate an RMS limit | {S['peak_only_violates_rms']} / {S['paths']} |",
        f"| T (TOTG-C) / T (TOTG-C peak only): the time the continuous limits cost | {fmt(S['T_over_peak_only'])} |",
        f"| T (TOTG-C) / T (TOPP-RA, peaks only) | {fmt(S['T_over_toppra'])} |",
        f"| T (TOPP-RA with reduced peaks) / T (TOTG-C): what bounding only peaks costs | "
        f"{fmt(S['reduced_toppra_over_T'])} |",
        f"| reduced-peak scale found by bisection | {fmt(S['reduced_scale'], 2)} |",
        f"| TOPP-RA runs that found no parameterisation | {len(S['toppra_errors'])}: {S['toppra_errors'][:5]} |", "",
        f"Wall time: TOTG-C {comp['seconds']['totgc']:.0f} s and peak-only {comp['seconds']['totgc_peak_only']:.0f} s "
        f"(one batched call each, compile included), TOPP-RA + reduced-peak TOPP-RA {comp['seconds']['toppra_both']:.0f} s "
        "(sequential, with the certifier).", "",
    ]
    (RESULTS / "toppra_comparison.md").write_text("\n".join(lines))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--paths", type=int, default=100)
    ap.add_argument("--waypoints", type=int, default=9)
    ap.add_argument("--intervals", type=int, default=4)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    import jax

    jax.config.update("jax_enable_x64", True)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as d:
        tables = demo_tables(Path(d))
    robot = tg.load_robot("ur5")
    with resources.as_file(resources.files("totgc_jax") / "data" / DEMO_LIMITS) as p:
        limits = tg.Limits.from_json(p)
    P = random_paths(robot, limits, "B", args.paths, args.waypoints, args.seed)
    comp = random_comparison(robot, limits, P, args.intervals)
    S = summary(comp["rows"])
    write(args, tables, comp, S, time.perf_counter() - t0)
    print((RESULTS / "toppra_comparison.md").read_text())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
