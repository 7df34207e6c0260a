"""Fan-out over worker processes (totgc_jax/distributed.py): `totgc batch --processes` and `--ray` (a
local Ray cluster) write the npz of a local `totgc batch`; a Ray chunk whose worker dies is rerun,
every path is present exactly once; a dead local worker gives its paths the status worker_error.

Tiny problems (ur5, 3 waypoints, 4 intervals per segment, 3 paths, chunks of 2: the last chunk is
padded; the shape of tests/test_plan.py's batch): the local batch compiles the solver once and fills the persistent compilation cache, from
which every worker loads it.
"""
import sys
import warnings

import numpy as np
import pytest

import totgc_jax as tg
from totgc_jax import distributed
from totgc_jax.cli import main

K = "4"
CHUNK = "2"


@pytest.fixture(scope="module")
def ray_cluster():  # module scope: the cluster's idle workers (JAX and a compiled solver each) go with this module
    ray = pytest.importorskip("ray")
    with warnings.catch_warnings():  # JAX's os.fork warning: Ray's subprocesses exec at once
        warnings.filterwarnings("ignore", message=r"os\.fork\(\) was called")
        ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield ray
    ray.shutdown()


@pytest.fixture(scope="module")
def batch(tmp_path_factory):
    """Paths (path 1 infeasible) and the npz of a local `totgc batch` of them."""
    d = tmp_path_factory.mktemp("ray")
    P = np.random.default_rng(5).uniform(-1.5, 1.5, size=(3, 3, 6))
    P[1, 2, 2] = 4.0  # outside the elbow's limits
    np.save(d / "P.npy", P)
    assert main(["batch", "--paths", str(d / "P.npy"), "--out", str(d / "local.npz"), "--intervals-per-segment", K,
                 "--chunk-size", CHUNK]) == 1  # path 1 is infeasible
    with np.load(d / "local.npz") as data:
        local = {k: data[k] for k in data.files}
    assert list(local["status"]) == ["certified", "infeasible", "certified"]
    return d, P, local


def assert_same_batch(data, local):
    assert set(data) == set(local)
    assert list(data["status"]) == list(local["status"])
    np.testing.assert_allclose(data["T"], local["T"], rtol=1e-9)  # NaN where infeasible, in both
    for k in ("t", "q", "qd", "qdd", "tau"):
        np.testing.assert_allclose(data[k], local[k], rtol=1e-9, atol=1e-12)
    np.testing.assert_array_equal(data["waypoint_index"], local["waypoint_index"])
    np.testing.assert_array_equal(data["joint_names"], local["joint_names"])


def test_cli_batch_in_processes_equals_local_batch(batch, capsys, monkeypatch):
    """Two worker processes, one chunk each: the same npz as the local batch, the bar over the chunks."""
    d, P, local = batch
    monkeypatch.setattr(sys.stderr, "isatty", lambda: True, raising=False)
    code = main(["batch", "--paths", str(d / "P.npy"), "--out", str(d / "processes.npz"), "--intervals-per-segment", K,
                 "--chunk-size", CHUNK, "--processes", "2"])
    assert code == 1  # path 1 is infeasible
    assert "planning (processes)" in capsys.readouterr().err
    with np.load(d / "processes.npz") as data:
        assert_same_batch({k: data[k] for k in data.files}, local)


def test_dead_local_worker_gives_worker_error(batch, tmp_path, monkeypatch):
    """Chunk 0 kills the only worker (os._exit): the pool is broken, nothing is rerun, and every path of
    both chunks has the status worker_error naming its chunk, in order."""
    d, P, local = batch
    monkeypatch.setenv(distributed.CRASH_ONCE_ENV, str(tmp_path))
    robot = tg.load_robot("ur5")
    result = tg.plan_processes(robot, tg.Limits.default(robot), P, int(K), chunk_size=int(CHUNK), processes=1)
    assert result.status == [distributed.WORKER_ERROR] * 3
    assert "chunk 0" in result[0].reason and "chunk 1" in result[2].reason


def test_short_last_chunk_reuses_the_solver_and_solves_only_its_paths(batch, monkeypatch):
    """A worker's last chunk of 1 path (chunks of 2) is solved as a batch of 2 with only that path
    active: the solver of the full chunks, no copy of the path solved; the same result as the local batch."""
    from totgc_jax import planner

    d, P, local = batch
    calls = []
    solve_padded = planner._solve_padded

    def spy(robot, limits, W, grid, options, warm_start, dtype, size):
        calls.append((len(W), size))
        return solve_padded(robot, limits, W, grid, options, warm_start, dtype, size)

    monkeypatch.setattr(planner, "_solve_padded", spy)
    robot = tg.load_robot("ur5")
    (result,) = distributed._plan_chunk(robot, tg.Limits.default(robot), P[2:], int(K), int(CHUNK), {}, 1, None)
    assert calls == [(1, 2)]
    np.testing.assert_allclose(result.T, local["T"][2], rtol=1e-9)
    with pytest.raises(ValueError, match="batch_size must be >= min"):
        next(tg.plan_chunks(robot, tg.Limits.default(robot), P, int(K), chunk_size=2, batch_size=1))


def test_worker_is_pinned_to_the_core_it_takes():
    """The pool's initializer takes the next core from the queue and pins the process to it."""
    import os
    import queue

    cores = os.sched_getaffinity(0)
    q = queue.Queue()
    q.put(max(cores))
    try:
        distributed._pin_worker(q)
        assert os.sched_getaffinity(0) == {max(cores)} and q.empty()
    finally:
        os.sched_setaffinity(0, cores)


def test_bad_fan_out_requests_raise(tmp_path, capsys):
    robot = tg.load_robot("ur5")
    with pytest.raises(ValueError, match="processes must be >= 1"):
        tg.plan_processes(robot, tg.Limits.default(robot), np.zeros((2, 3, 6)), 2, processes=0)
    with pytest.raises(TypeError, match="plan_processes got unexpected keyword"):
        tg.plan_processes(robot, tg.Limits.default(robot), np.zeros((2, 3, 6)), 2, chunksize=2)
    np.save(tmp_path / "P.npy", np.zeros((2, 3, 6)))
    code = main(["batch", "--paths", str(tmp_path / "P.npy"), "--out", str(tmp_path / "never.npz"), "--ray",
                 "--processes", "2"])
    err = capsys.readouterr().err
    assert code == 2 and "--ray and --processes" in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "never.npz").exists()


def test_cli_batch_on_ray_equals_local_batch(ray_cluster, batch, capsys, monkeypatch):
    d, _, local = batch
    monkeypatch.setattr(sys.stderr, "isatty", lambda: True, raising=False)
    code = main(["batch", "--paths", str(d / "P.npy"), "--out", str(d / "ray.npz"), "--intervals-per-segment", K,
                 "--chunk-size", CHUNK, "--ray"])
    captured = capsys.readouterr()
    assert code == 1 and "2/3 certified" in captured.out and "path 1: infeasible" in captured.out
    assert "planning (ray)" in captured.err and "2/2" in captured.err  # the bar, over the chunks
    with np.load(d / "ray.npz") as data:
        assert_same_batch({k: data[k] for k in data.files}, local)


def test_worker_killed_on_first_try_is_rerun(ray_cluster, batch, tmp_path, monkeypatch):
    """Every chunk task kills its own worker (os._exit) on its first try; Ray reruns it: every path
    present exactly once, in order, the same results as the local batch."""
    d, P, local = batch
    monkeypatch.setenv(distributed.CRASH_ONCE_ENV, str(tmp_path))
    robot = tg.load_robot("ur5")
    result = tg.plan_ray(robot, tg.Limits.default(robot), P, int(K), chunk_size=int(CHUNK), max_retries=2)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["chunk0", "chunk1"]  # both chunks did die once
    assert len(result) == len(P)
    for i, p in enumerate(result.paths):  # each its own path, exactly once: its first waypoint is P[i, 0]
        if p.trajectory is not None:
            np.testing.assert_allclose(p.trajectory.q[0], P[i, 0], atol=1e-9)
    result.save(tmp_path / "crash.npz")
    with np.load(tmp_path / "crash.npz") as data:
        assert_same_batch({k: data[k] for k in data.files}, local)


def test_chunk_out_of_retries_keeps_the_other_paths(ray_cluster, batch, tmp_path, monkeypatch):
    """No retry left: the dead chunk's paths get status worker_error, the other chunk's are kept."""
    d, P, local = batch
    (tmp_path / "chunk1").touch()  # chunk 1 has had its crash: it runs; chunk 0 dies with no retry left
    monkeypatch.setenv(distributed.CRASH_ONCE_ENV, str(tmp_path))
    robot = tg.load_robot("ur5")
    result = tg.plan_ray(robot, tg.Limits.default(robot), P, int(K), chunk_size=int(CHUNK), max_retries=0)
    assert result.status == [distributed.WORKER_ERROR, distributed.WORKER_ERROR, "certified"]
    assert "chunk 0" in result[0].reason
    np.testing.assert_allclose(result.T[2], local["T"][2], rtol=1e-9)


def test_batch_ray_without_ray_installed(tmp_path, capsys, monkeypatch):
    d = tmp_path
    np.save(d / "P.npy", np.zeros((2, 3, 6)))
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError
    code = main(["batch", "--paths", str(d / "P.npy"), "--out", str(d / "never.npz"), "--ray"])
    err = capsys.readouterr().err
    assert code == 2 and len(err.strip().splitlines()) == 1 and "pip install" in err, err
    assert not (d / "never.npz").exists()
