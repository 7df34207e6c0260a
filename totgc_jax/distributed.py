"""Fan-out of a batch of independent paths over worker processes: one per CPU core of this machine
(:func:`plan_processes`), or a Ray cluster (:func:`plan_ray`, ``pip install 'totgc_jax[ray]'``).

The paths are split into chunks of ``chunk_size``; every chunk is one task that runs
:func:`totgc_jax.plan_chunks` in a worker and returns its :class:`~totgc_jax.PathResult` s
(NumPy arrays only: trajectories and certificates). Every chunk has the same shape (the last
one is padded; on a CPU the padding costs no solve), so a worker compiles the solver once and
reuses it for every later chunk it runs; the persistent compilation cache
(``enable_compilation_cache``: ``TOTGC_CACHE_DIR`` or ``~/.cache/totgc_jax``) serves the workers
started after the first. Results are placed by chunk index, so the gathered
:class:`~totgc_jax.PlanResult` is in input order and holds every path exactly once, whatever the
order the chunks finish in and however often a chunk was retried.

Why processes on one machine: the solver's steps are many small kernels, which XLA's CPU runtime
spreads over a thread pool the size of the process's CPU set; on a 2-core CPU two processes
pinned to one core each plan more than twice as many paths per second as one process on both
(``benchmarks/results/processes_*.md``). :func:`plan_processes` starts
each worker pinned to its own core before its JAX runtime starts.

Faults: with Ray, a worker that dies mid-chunk (killed, out of memory, node lost) has its chunk
rerun, up to ``max_retries`` times. A path that fails to plan is no fault: it comes back with its
named status ("infeasible", "not_converged", "violates_limits", ...) and is not retried. A chunk
that still fails (its retries spent, a dead local worker, or an exception in the task) gives its
paths the status ``"worker_error"`` with the error as reason; the other chunks are kept.
"""
from __future__ import annotations

import multiprocessing
import os
import warnings
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Optional, Sequence, Tuple, Union

import numpy as np

from .limits import Limits
from .planner import PathResult, PlanResult, Progress
from .robot.model import Robot

#: status of the paths of a chunk whose task failed for good (retries spent, or an exception)
WORKER_ERROR = "worker_error"
#: test hook: a folder; the first try of every chunk task creates a marker file there and kills its worker
CRASH_ONCE_ENV = "TOTGC_TEST_CRASH_ONCE"


def import_ray():
    """The ``ray`` module, or ImportError with the one-line remedy."""
    try:
        import ray
    except ImportError:
        raise ImportError("Ray is not installed: pip install 'totgc_jax[ray]' (or pip install ray)") from None
    return ray


def _check_reachable(address: Optional[str], timeout: float = 10.0) -> None:
    """ConnectionError unless a TCP connection to ``address`` (HOST:PORT or ray://HOST:PORT) opens within
    ``timeout`` s: ray.init itself keeps retrying an unreachable head for minutes. None and "auto" pass."""
    import socket

    if not address or address in ("auto", "local"):
        return
    host, _, port = address.split("://", 1)[-1].rpartition(":")
    if not host or not port.isdigit():
        raise ValueError(f"Ray address {address!r}: expected HOST:PORT, ray://HOST:PORT or auto")
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=timeout).close()
    except OSError as e:
        raise ConnectionError(f"cannot reach the Ray head at {address}: {e.strerror or e}") from None


def _plan_chunk(robot, limits, W, intervals_per_segment, size, kwargs, index, crash_once):
    """Body of the chunk task (runs on a worker): W (b, N+1, n), b <= size -> b PathResults."""
    if crash_once:  # test hook: kill this worker the first time this chunk runs
        marker = os.path.join(crash_once, f"chunk{index}")
        if not os.path.exists(marker):
            open(marker, "w").close()
            os._exit(1)
    from .cli import enable_compilation_cache
    from .planner import plan_chunks

    enable_compilation_cache()
    results = []  # batch_size: a short last chunk reuses the solver of every other one
    for _, chunk in plan_chunks(robot, limits, np.asarray(W, dtype=float), intervals_per_segment, chunk_size=size,
                                batch_size=size, **kwargs):
        results.extend(chunk.paths)
    return results


def plan_ray(
    robot: Robot,
    limits: Limits,
    W,
    intervals_per_segment: Union[int, Sequence[int]] = 10,
    *,
    chunk_size: int = 64,
    address: Optional[str] = None,
    max_retries: int = 3,
    cpus_per_task: float = 1,
    memory_per_task: Optional[int] = None,
    progress: bool = False,
    **plan_kwargs,
) -> PlanResult:
    """Plan a batch W (B, N+1, n) on a Ray cluster, one task per chunk of ``chunk_size`` paths.

    The same paths, statuses and trajectories as ``tg.plan(robot, limits, W, intervals_per_segment,
    chunk_size=chunk_size)`` in one process (the solver solves every path on its own), in input order.
    address: the cluster to use when Ray is not initialized yet (``"auto"``, ``"HOST:6379"``,
    ``"ray://HOST:10001"``; None: ``RAY_ADDRESS``, else a new local cluster, shut down at the end);
    when Ray is initialized already, its cluster is used. max_retries: reruns of a chunk whose worker
    died. cpus_per_task / memory_per_task (bytes): the resources Ray reserves for a chunk task.
    progress: a tqdm bar over the chunks, in order of completion. plan_kwargs: ``warm_start``,
    ``dtype``, ``options``, ``payload`` of :func:`totgc_jax.plan_chunks`.
    """
    ray = import_ray()
    _check_batch(robot, limits, W, chunk_size, plan_kwargs, "plan_ray")
    size, parts = _split(W, chunk_size)
    started = False
    if not ray.is_initialized():
        _check_reachable(address)
        try:
            with warnings.catch_warnings():  # JAX's warning on os.fork: Ray's subprocesses exec at once
                warnings.filterwarnings("ignore", message=r"os\.fork\(\) was called")
                ray.init(address=address, include_dashboard=False)
        except Exception as e:  # ConnectionError, ValueError, RuntimeError, ...: one line for the caller
            first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
            raise ConnectionError(f"cannot start or reach the Ray cluster {address or '(local)'}: {first}") from None
        started = True
    try:
        options = dict(num_cpus=cpus_per_task, max_retries=max_retries, retry_exceptions=False)
        if memory_per_task:
            options["memory"] = int(memory_per_task)
        task = ray.remote(_plan_chunk).options(**options)
        robot_ref, limits_ref = ray.put(robot), ray.put(limits)
        crash_once = os.environ.get(CRASH_ONCE_ENV) or None
        refs = [task.remote(robot_ref, limits_ref, Wk, intervals_per_segment, size, plan_kwargs, k, crash_once)
                for k, Wk in enumerate(parts)]
        chunks = _gather(ray, refs, [len(Wk) for Wk in parts], progress)
    finally:
        if started:
            ray.shutdown()
    return PlanResult(tuple(p for chunk in chunks for p in chunk))


def _gather(ray, refs, counts, progress: bool) -> list:
    """The results of the chunk tasks ``refs`` in their order; a failed chunk: ``counts[k]`` error results."""
    index = {ref: k for k, ref in enumerate(refs)}
    chunks = [None] * len(refs)
    with Progress(progress, len(refs), "planning (ray)", "chunk") as bar:
        pending = list(refs)
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            for ref in done:
                k = index[ref]
                chunks[k] = _chunk_or_error(lambda: ray.get(ref), k, counts[k])
                bar.update()
    return chunks


def _chunk_or_error(get, k: int, count: int) -> list:
    """The PathResults ``get()`` returns for chunk k, or, if it raises (the task's exception, or its
    worker died for good), ``count`` results of status WORKER_ERROR naming the error."""
    try:
        result = get()
        if len(result) != count:
            raise RuntimeError(f"chunk {k} returned {len(result)} paths, expected {count}")
        return result
    except Exception as e:
        lines = [s for s in str(e).splitlines() if s.strip()]
        reason = f"chunk {k}: {type(e).__name__}: {lines[-1].strip() if lines else ''}"
        return [PathResult(np.nan, WORKER_ERROR, None, None, reason=reason)] * count


def _split(W, chunk_size: int) -> Tuple[int, list]:
    """(size, chunks): W (B, N+1, n) cut into float arrays of ``size`` = min(chunk_size, B) paths, the last
    one shorter when B is no multiple of it."""
    size = min(chunk_size, len(W))
    return size, [np.asarray(W[a:a + size], dtype=float) for a in range(0, len(W), size)]


def _check_batch(robot, limits, W, chunk_size: int, plan_kwargs: dict, name: str) -> None:
    """ValueError / TypeError for a malformed batch, chunk size or keyword argument of ``name``."""
    limits.validate(robot)
    if np.ndim(W) != 3:
        raise ValueError(f"a batch of paths must have shape (B, N+1, n), got {np.shape(W)}")
    if chunk_size < 1:
        raise ValueError(f"chunk_size must be >= 1, got {chunk_size}")
    unknown = set(plan_kwargs) - {"warm_start", "dtype", "options", "payload"}
    if unknown:
        raise TypeError(f"{name} got unexpected keyword argument(s) {sorted(unknown)}")


def _cores() -> list:
    """The CPU cores this process may run on (all of them where the OS has no affinity call)."""
    return sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else list(range(os.cpu_count() or 1))


def _pin_worker(cores) -> None:
    """Process-pool initializer: pin this worker to the next core from the queue ``cores``, before its
    JAX runtime starts (XLA sizes its CPU thread pool from the process's CPU set); Linux only."""
    core = cores.get()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {core})


def plan_processes(
    robot: Robot,
    limits: Limits,
    W,
    intervals_per_segment: Union[int, Sequence[int]] = 10,
    *,
    processes: Optional[int] = None,
    chunk_size: int = 1,
    progress: bool = False,
    **plan_kwargs,
) -> PlanResult:
    """Plan a batch W (B, N+1, n) in worker processes on this machine, each pinned to its own CPU core
    (on Linux; elsewhere the workers are not pinned).

    The same paths, statuses and trajectories as ``tg.plan(robot, limits, W, intervals_per_segment,
    chunk_size=chunk_size)`` in one process, in input order, in less time on a multi-core CPU.
    processes: how many workers (default: one per core this process may run on, at most one per
    chunk); more workers than cores share them. chunk_size: paths per task (default 1: the workers
    share the paths evenly however long each takes, and compile the solver of a single path, the
    program ``tg.plan(robot, limits, W[i])`` uses). The workers start with the "spawn" method, for
    this call only: a script that calls this must keep its top-level code under
    ``if __name__ == "__main__":``. Each compiles the solver, or loads it from the persistent
    compilation cache, which they turn on (:func:`~totgc_jax.enable_compilation_cache`). A worker
    that dies (killed, out of memory) gives its chunk and every chunk not finished yet the status
    ``"worker_error"``. progress: a tqdm bar over the chunks. plan_kwargs: ``warm_start``,
    ``dtype``, ``options``, ``payload`` of :func:`totgc_jax.plan_chunks`.
    """
    _check_batch(robot, limits, W, chunk_size, plan_kwargs, "plan_processes")
    cores = _cores()
    count = len(cores) if processes is None else processes
    if count < 1:
        raise ValueError(f"processes must be >= 1, got {processes}")
    size, parts = _split(W, chunk_size)
    count = min(count, len(parts))
    context = multiprocessing.get_context("spawn")
    queue = context.Queue()
    for i in range(count):
        queue.put(cores[i % len(cores)])
    crash_once = os.environ.get(CRASH_ONCE_ENV) or None
    chunks = [None] * len(parts)
    with ProcessPoolExecutor(count, mp_context=context, initializer=_pin_worker, initargs=(queue,)) as pool, \
            Progress(progress, len(chunks), "planning (processes)", "chunk") as bar:
        futures = {pool.submit(_plan_chunk, robot, limits, Wk, intervals_per_segment, size, plan_kwargs, k, crash_once): k
                   for k, Wk in enumerate(parts)}
        for future in as_completed(futures):
            k = futures[future]
            chunks[k] = _chunk_or_error(future.result, k, len(parts[k]))
            bar.update()
    return PlanResult(tuple(p for chunk in chunks for p in chunk))
