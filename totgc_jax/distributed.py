"""Fan-out of a batch of independent paths over a Ray cluster (``pip install 'totgc_jax[ray]'``).

The paths are split into chunks of ``chunk_size``; every chunk is one Ray task that runs
:func:`totgc_jax.plan_chunks` on a worker and returns its :class:`~totgc_jax.PathResult` s
(NumPy arrays only: trajectories and certificates). Every chunk has the same shape (the last
one is padded with copies of its first path, dropped again), so a worker compiles the solver
once and reuses it for every later chunk it runs; the persistent compilation cache of the
worker's node (``enable_compilation_cache``: ``TOTGC_CACHE_DIR`` or ``~/.cache/totgc_jax``)
serves the workers started after the first. Results are placed by chunk index, so the gathered
:class:`~totgc_jax.PlanResult` is in input order and holds every path exactly once, whatever the
order the chunks finish in and however often a chunk was retried.

Faults: a worker that dies mid-chunk (killed, out of memory, node lost) has its chunk rerun by
Ray, up to ``max_retries`` times. A path that fails to plan is no fault: it comes back with its
named status ("infeasible", "not_converged", "violates_limits", ...) and is not retried. A chunk
that still fails (its retries spent, or an exception in the task) gives its paths the status
``"worker_error"`` with the error as reason; the other chunks are kept.
"""
from __future__ import annotations

import os
import warnings
from typing import Optional, Sequence, Union

import numpy as np

from .limits import Limits
from .planner import PathResult, PlanResult
from .robot.model import Robot

#: status of the paths of a chunk whose task failed for good (retries spent, or an exception)
WORKER_ERROR = "worker_error"
#: test hook: a folder; the first try of every chunk task creates a marker file there and kills its worker
CRASH_ONCE_ENV = "TOTGC_RAY_TEST_CRASH_ONCE"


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
    W = np.asarray(W, dtype=float)
    b = len(W)
    if b < size:  # the shape of every other chunk: one compile per worker
        W = np.concatenate([W, np.repeat(W[:1], size - b, axis=0)])
    results = []
    for _, chunk in plan_chunks(robot, limits, W, intervals_per_segment, chunk_size=size, **kwargs):
        results.extend(chunk.paths)
    return results[:b]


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
    limits.validate(robot)
    if np.ndim(W) != 3:
        raise ValueError(f"a batch of paths must have shape (B, N+1, n), got {np.shape(W)}")
    if chunk_size < 1:
        raise ValueError(f"chunk_size must be >= 1, got {chunk_size}")
    unknown = set(plan_kwargs) - {"warm_start", "dtype", "options", "payload"}
    if unknown:
        raise TypeError(f"plan_ray got unexpected keyword argument(s) {sorted(unknown)}")
    B = len(W)
    size = min(chunk_size, B)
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
        firsts = list(range(0, B, size))
        refs = [task.remote(robot_ref, limits_ref, np.asarray(W[a:a + size], dtype=float), intervals_per_segment, size,
                            plan_kwargs, k, crash_once) for k, a in enumerate(firsts)]
        chunks = _gather(ray, refs, [min(size, B - a) for a in firsts], progress)
    finally:
        if started:
            ray.shutdown()
    return PlanResult(tuple(p for chunk in chunks for p in chunk))


def _gather(ray, refs, counts, progress: bool) -> list:
    """The results of the chunk tasks ``refs`` in their order; a failed chunk: ``counts[k]`` error results."""
    index = {ref: k for k, ref in enumerate(refs)}
    chunks = [None] * len(refs)
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=len(refs), unit="chunk", desc="planning (ray)")
    pending = list(refs)
    try:
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            for ref in done:
                k = index[ref]
                try:
                    result = ray.get(ref)
                    if len(result) != counts[k]:
                        raise RuntimeError(f"chunk {k} returned {len(result)} paths, expected {counts[k]}")
                except Exception as e:  # the task's exception, or its worker died max_retries + 1 times
                    lines = [s for s in str(e).splitlines() if s.strip()]
                    reason = f"chunk {k}: {type(e).__name__}: {lines[-1].strip() if lines else ''}"
                    result = [PathResult(np.nan, WORKER_ERROR, None, None, reason=reason)] * counts[k]
                chunks[k] = result
                if bar is not None:
                    bar.update(1)
    finally:
        if bar is not None:
            bar.close()
    return chunks
