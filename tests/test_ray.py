"""Fan-out on a local Ray cluster (totgc_jax/distributed.py): `totgc batch --ray` writes the npz of a
local `totgc batch`; a chunk whose worker dies is rerun, every path is present exactly once.

Tiny problems (ur5, 3 waypoints, 2 intervals per segment, 3 paths, chunks of 2: the last chunk is
padded): the local batch compiles the solver once and fills the persistent compilation cache, from
which every Ray worker loads it.
"""
import sys
import warnings

import numpy as np
import pytest

import totgc_jax as tg
from totgc_jax import distributed
from totgc_jax.cli import main

K = "2"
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
