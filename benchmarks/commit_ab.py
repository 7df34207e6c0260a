"""Two commits' solve times on the same paths, alternated in one run: is this change faster?

    python benchmarks/commit_ab.py --baseline 632470b --limit-set B --paths 0 1 2 3 --rounds 2 [--in-process]

Checks the baseline commit out into a temporary git worktree, then runs benchmarks/solver_options.py
(default options) with each tree's package on PYTHONPATH, one process per tree and round, baseline
first, alternating, each with its own fresh compilation cache. With ``--in-process`` both packages
are imported into this process instead (the baseline's copied as ``totgc_jax_baseline``: its imports
are relative), each compiles on its first ``plan`` call, and every path is then planned by the two in
turn, which goes first alternating path by path: a load that changes over minutes on a shared machine
weighs on both alike. The times are ``tg.plan``'s per path after its compile; the ratio is the
baseline's total over this tree's, per round and over all rounds. Writes
benchmarks/results/<--name>.{json,md} (default commit_ab_<set>).
"""
from __future__ import annotations

import argparse
import datetime
import importlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from planner_vs_ipopt import limit_set, machine, random_paths, write_results  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def _git(*args, cwd=ROOT) -> str:
    return subprocess.run(["git", *args], cwd=cwd, check=True, capture_output=True, text=True).stdout.strip()


def _run(tree: Path, args, out: Path, cache: str) -> dict:
    env = dict(os.environ, PYTHONPATH=str(tree), TOTGC_CACHE_DIR=cache)
    cmd = [sys.executable, str(ROOT / "benchmarks" / "solver_options.py"), "--limit-set", args.limit_set,
           "--paths", *map(str, args.paths), "--waypoints", str(args.waypoints), "--name", str(out)]
    subprocess.run(cmd, cwd=tree, env=env, check=True, capture_output=True)
    return json.loads(out.with_suffix(".json").read_text())


def _in_process(args, base_tree: Path, tmp: str) -> list:
    """The rounds of --in-process: (tree, round, runs, first call) as the subprocess runs record them."""
    shutil.copytree(base_tree / "totgc_jax", Path(tmp) / "pkgs" / "totgc_jax_baseline")
    sys.path.insert(0, str(Path(tmp) / "pkgs"))
    packages = {"baseline": importlib.import_module("totgc_jax_baseline"), "this": importlib.import_module("totgc_jax")}
    if Path(packages["this"].__file__).parents[1] != ROOT:
        raise SystemExit(f"--in-process: totgc_jax is imported from {packages['this'].__file__}, not this tree")
    robot = packages["this"].load_robot("ur5")
    limits = limit_set(robot, args.limit_set)
    P = random_paths(robot, limits, args.limit_set, max(args.paths) + 1, args.waypoints, 0)
    setup, first = {}, {}
    for label, pkg in packages.items():
        robot = pkg.load_robot("ur5")
        setup[label] = (pkg, robot, pkg.Limits.from_dict(limits.to_dict()))
        t0 = time.perf_counter()
        pkg.plan(robot, setup[label][2], P[args.paths[0]], 10)
        first[label] = time.perf_counter() - t0
        print(f"{label}: first call (compile included) {first[label]:.1f} s", flush=True)
    rounds = []
    for r in range(args.rounds):
        runs = {"baseline": [], "this": []}
        for k, i in enumerate(args.paths):
            for label in (("baseline", "this") if (r + k) % 2 == 0 else ("this", "baseline")):
                pkg, robot, lim = setup[label]
                t0 = time.perf_counter()
                res = pkg.plan(robot, lim, P[i], 10)
                runs[label].append(dict(path=i, wall_s=time.perf_counter() - t0, T=res.T, status=res.status,
                                        inner=res.inner_iterations, warm_start_inner=res.warm_start_iterations))
        for label in ("baseline", "this"):
            rounds.append(dict(round=r, tree=label, runs=runs[label], first_call_s=first[label]))
            print(f"round {r} {label}: {sum(x['wall_s'] for x in runs[label]):.1f} s", flush=True)
    return rounds


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline", required=True, help="the commit to compare this tree with")
    ap.add_argument("--limit-set", choices=("A", "B"), default="B")
    ap.add_argument("--paths", type=int, nargs="+", default=[0, 1, 2, 3])
    ap.add_argument("--waypoints", type=int, default=10)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--name", default=None)
    ap.add_argument("--in-process", action="store_true", help="both packages in this process, path by path in turn")
    args = ap.parse_args(argv)
    head = _git("rev-parse", "--short", "HEAD") + ("+dirty" if _git("status", "--porcelain", "--", "totgc_jax") else "")
    base = _git("rev-parse", "--short", args.baseline)
    out = dict(command="python benchmarks/commit_ab.py " + " ".join(sys.argv[1:] if argv is None else argv),
               date=datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
               machine=machine(), trees={"baseline": base, "this": head}, rounds=[])
    with tempfile.TemporaryDirectory() as tmp:
        tree = Path(tmp) / "baseline"
        _git("worktree", "add", "--detach", str(tree), base)
        try:
            if args.in_process:
                out["rounds"] = _in_process(args, tree, tmp)
            for r in range(0 if args.in_process else args.rounds):
                for label, t in (("baseline", tree), ("this", ROOT)):
                    res = _run(t, args, Path(tmp) / f"{label}_{r}", tempfile.mkdtemp(dir=tmp))
                    first = res["first_call_s"]["{}"]
                    out["rounds"].append(dict(round=r, tree=label, runs=res["runs"], first_call_s=first))
                    total = sum(x["wall_s"] for x in res["runs"])
                    print(f"round {r} {label}: {total:.1f} s, steps {sum(x['inner'] + x['warm_start_inner'] for x in res['runs'])}, "
                          f"first call (compile included) {first:.1f} s", flush=True)
        finally:
            _git("worktree", "remove", "--force", str(tree))
    out["machine_after"] = machine()
    wall = lambda label, r=None: sum(x["wall_s"] for rd in out["rounds"] if rd["tree"] == label
                                     and (r is None or rd["round"] == r) for x in rd["runs"])
    md = [f"# This tree ({head}) against {base}: ur5 set {args.limit_set}, paths {args.paths}, {args.waypoints} waypoints x 10 intervals"
          + (", in one process" if args.in_process else ""), "",
          f"- command: `{out['command']}`", f"- date: {out['date']}",
          f"- machine: {out['machine']['cores']} cores, load average before "
          f"{', '.join(f'{x:.1f}' for x in out['machine']['load_average'])}, after "
          f"{', '.join(f'{x:.1f}' for x in out['machine_after']['load_average'])}", "",
          "| round | tree | path | T (s) | status | Newton steps (stage) | wall (s) |", "|---|---|---|---|---|---|---|"]
    for rd in out["rounds"]:
        for x in rd["runs"]:
            md.append(f"| {rd['round']} | {out['trees'][rd['tree']]} | {x['path']} | {x['T']:.6f} | {x['status']} | "
                      f"{x['inner']} ({x['warm_start_inner']}) | {x['wall_s']:.2f} |")
    first = {(rd["tree"], rd["round"]): rd["first_call_s"] for rd in out["rounds"]}
    md += [""] + [f"- round {r}: {wall('baseline', r):.1f} s against {wall('this', r):.1f} s, "
                  f"{wall('baseline', r) / wall('this', r):.2f}x; first call, compile included: "
                  f"{first['baseline', r]:.1f} s against {first['this', r]:.1f} s" for r in range(args.rounds)]
    md.append(f"- all rounds: {wall('baseline'):.1f} s against {wall('this'):.1f} s, {wall('baseline') / wall('this'):.2f}x")
    write_results(args.name or f"commit_ab_{args.limit_set}", out, md)


if __name__ == "__main__":
    main()
