"""Throughput of batched inverse dynamics (RNEA) in JAX against Pinocchio's ``pin.rnea`` loop.

For ur5 and panda, float64 and float32, and batch sizes 1, 100, 10k, 100k:

* JAX: ``inverse_dynamics`` jitted with the robot closed over (its parameters become
  compile-time constants) on one (B, n) batch. The first call (trace +
  compile + run) is reported separately; steady state is the median over repeated
  calls (each ``block_until_ready``) with min and max.
* Pinocchio: ``pin.rnea`` in a Python loop over min(B, 10k) samples (float64, its
  only type), median over repeats, reported as evaluations/s.

Run ``python benchmarks/dynamics.py``; writes ``results/dynamics.md`` and
``results/dynamics.json`` next to this file.
"""
from __future__ import annotations

import datetime
import importlib.metadata
import json
import os
import platform
import sys
import time
from pathlib import Path

import jax
import numpy as np
import pinocchio as pin

import totgc_jax as tg
from totgc_jax.robot import inverse_dynamics, pinocchio_model

ROBOTS = ["ur5", "panda"]
DTYPES = ["float64", "float32"]
BATCHES = [1, 100, 10_000, 100_000]
PIN_SUBSAMPLE = 10_000
TARGET_S = 0.5  # approximate time spent on the steady-state repeats of one configuration
RESULTS = Path(__file__).parent / "results"


def states(robot, batch, seed=0):
    """Random (q, qd, qdd) of shape (batch, n): q over the joint range, qd up to the velocity limit."""
    rng = np.random.default_rng(seed)
    lo = np.clip(robot.position_lower, -2 * np.pi, 2 * np.pi)
    hi = np.clip(robot.position_upper, -2 * np.pi, 2 * np.pi)
    q = rng.uniform(lo, hi, (batch, robot.n))
    qd = rng.uniform(-1.0, 1.0, (batch, robot.n)) * robot.velocity_limit
    qdd = rng.uniform(-10.0, 10.0, (batch, robot.n))
    return q, qd, qdd


def repeat_timing(fn, first_s):
    """Median, min, max wall time of ``fn()`` over enough repeats to fill about ``TARGET_S``."""
    n = int(np.clip(TARGET_S / max(first_s, 1e-6), 5, 200))
    times = []
    for _ in range(n):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return float(np.median(times)), float(np.min(times)), float(np.max(times)), n


def bench_jax(robot, dtype, batch):
    """First-call and steady-state timings of the jitted, batched inverse dynamics."""
    with jax.enable_x64(dtype == "float64"):
        args = [jax.device_put(x.astype(dtype)) for x in states(robot, batch)]
        f = jax.jit(lambda q, qd, qdd: inverse_dynamics(robot, q, qd, qdd))
        t = time.perf_counter()
        f(*args).block_until_ready()
        first = time.perf_counter() - t
        t = time.perf_counter()
        f(*args).block_until_ready()
        median, lo, hi, n = repeat_timing(lambda: f(*args).block_until_ready(), time.perf_counter() - t)
    return dict(first_call_s=first, compile_s=first - median, median_s=median, min_s=lo, max_s=hi,
                repeats=n, evals_per_s=batch / median)


def bench_pinocchio(robot, batch):
    """``pin.rnea`` in a Python loop over min(batch, PIN_SUBSAMPLE) samples."""
    model = pinocchio_model(robot)
    data = model.createData()
    samples = list(zip(*states(robot, min(batch, PIN_SUBSAMPLE))))

    def loop():
        for q, qd, qdd in samples:
            pin.rnea(model, data, q, qd, qdd)

    t = time.perf_counter()
    loop()
    median, lo, hi, n = repeat_timing(loop, time.perf_counter() - t)
    return dict(samples=len(samples), median_s=median, min_s=lo, max_s=hi, repeats=n,
                evals_per_s=len(samples) / median)


def machine_info():
    """CPU model and cores, platform, load and package versions, for the report."""
    cpu = "unknown"
    with open("/proc/cpuinfo") as f:
        for line in f:
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    versions = {p: importlib.metadata.version(p) for p in ("jax", "jaxlib", "pin", "numpy", "totgc_jax")}
    return dict(cpu=cpu, cores=len(os.sched_getaffinity(0)), python=platform.python_version(),
                platform=platform.platform(), jax_devices=[str(d) for d in jax.devices()],
                load_average_at_start=list(os.getloadavg()), versions=versions)


def si(x):
    """Compact number: 1.2e+06 -> '1.2 M'."""
    for scale, suffix in ((1e9, " G"), (1e6, " M"), (1e3, " k")):
        if x >= scale:
            return f"{x / scale:.3g}{suffix}"
    return f"{x:.3g}"


def span(r):
    """Median call time with [min, max], in ms."""
    return f"{r['median_s'] * 1e3:.3g} ms [{r['min_s'] * 1e3:.3g}, {r['max_s'] * 1e3:.3g}]"


def markdown(report):
    """The report as a Markdown page."""
    m = report["machine"]
    lines = [
        "# Batched inverse dynamics: JAX vs Pinocchio",
        "",
        f"- command: `{report['command']}`",
        f"- date (UTC): {report['date']}",
        f"- machine: {m['cores']} cores, {m['cpu']}; {m['platform']}; JAX devices {', '.join(m['jax_devices'])}",
        f"- load average at start (1/5/15 min): {', '.join(f'{x:.2f}' for x in m['load_average_at_start'])}"
        " (above the core count, other jobs shared the CPUs: timings are noisy, compare within one run)",
        "- versions: python " + m["python"] + ", " + ", ".join(f"{k} {v}" for k, v in m["versions"].items()),
        f"- total runtime: {report['runtime_s']:.0f} s",
        "",
        "JAX: `inverse_dynamics` jitted with the robot closed over, on one (B, n) batch; steady state is",
        "the median over repeated calls (each `block_until_ready`), [min, max] in brackets;",
        "first call = trace + compile + run.",
        f"Pinocchio: `pin.rnea` in a Python loop over min(B, {PIN_SUBSAMPLE}) samples, float64.",
        "",
        "| robot | B | JAX f64 evals/s | JAX f32 evals/s | Pinocchio loop evals/s | JAX f64 / Pinocchio "
        "| f64 call median [min, max] | f32 call median [min, max] | first call f64 / f32 |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for row in report["rows"]:
        j64, j32, p = row["jax"]["float64"], row["jax"]["float32"], row["pinocchio"]
        lines.append(
            f"| {row['robot']} | {row['batch']:,} | {si(j64['evals_per_s'])} | {si(j32['evals_per_s'])} "
            f"| {si(p['evals_per_s'])} | {j64['evals_per_s'] / p['evals_per_s']:.3g}x | {span(j64)} | {span(j32)} "
            f"| {j64['first_call_s']:.2f} s / {j32['first_call_s']:.2f} s |"
        )
    return "\n".join(lines) + "\n"


def main():
    start = time.perf_counter()
    report = dict(command="python " + " ".join(sys.argv),
                  date=datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M:%S"),
                  machine=machine_info(), rows=[])
    for name in ROBOTS:
        robot = tg.load_robot(name)
        for batch in BATCHES:
            row = dict(robot=name, n=robot.n, batch=batch,
                       jax={dt: bench_jax(robot, dt, batch) for dt in DTYPES},
                       pinocchio=bench_pinocchio(robot, batch))
            report["rows"].append(row)
            print(f"{name:6s} B={batch:>7,}: JAX f64 {si(row['jax']['float64']['evals_per_s'])}/s, "
                  f"f32 {si(row['jax']['float32']['evals_per_s'])}/s, "
                  f"Pinocchio {si(row['pinocchio']['evals_per_s'])}/s", flush=True)
    report["runtime_s"] = time.perf_counter() - start
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "dynamics.json").write_text(json.dumps(report, indent=2) + "\n")
    (RESULTS / "dynamics.md").write_text(markdown(report))
    print(markdown(report))


if __name__ == "__main__":
    main()
