"""The planner: certified results, batch = single, infeasibility detection, bad input."""
import numpy as np
import pytest

import totgc_jax as tg
from totgc_jax.certify import certify

K = 4  # intervals per segment: small problems keep compile and solve times short


@pytest.fixture(scope="module")
def limits(robot):
    return tg.Limits.default(robot, acceleration=10.0)


@pytest.fixture(scope="module")
def paths():
    rng = np.random.default_rng(7)
    return rng.uniform(-1.5, 1.5, size=(2, 3, 6))


@pytest.fixture(scope="module")
def batch(robot, limits, paths):
    return tg.plan(robot, limits, paths, K)


@pytest.fixture(scope="module")
def single(robot, limits, paths):
    return tg.plan(robot, limits, paths[0], K)


def test_batch_paths_are_certified(batch, robot, limits, paths):
    assert batch.status == ["certified", "certified"]
    for p, W in zip(batch.paths, paths):
        # re-check independently of the result's own certificate
        assert certify(robot, limits, W, p.trajectory).certified
        assert p.converged


def test_solution_is_tight(batch, robot, limits, paths):
    """1% faster violates a limit: the planner did not leave time on the table."""
    p = batch[0]
    faster = p.trajectory.time_scaled(robot, 0.99)
    assert not certify(robot, limits, paths[0], faster).certified


def test_batch_equals_single(batch, single):
    """Same optimum to the solver's convergence tolerance (XLA batches the kernels differently,
    so the iterates drift apart at round-off level and meet again at the optimum). The motion
    of a joint that no active limit pins down is not unique, so T and the binding figure are
    compared (several limits are active at once), not every joint's trajectory."""
    assert single.certified
    assert abs(single.T - batch[0].T) <= 1e-7 * single.T
    assert abs(single.certificate.worst_ratio - batch[0].certificate.worst_ratio) <= 1e-5


def test_rms_limits_cost_time(batch, robot, limits, paths):
    """The peak-only plan of the same path is faster and violates an RMS limit."""
    fast = tg.plan(robot, limits.peak_only(), paths[0], K)
    assert fast.certified and fast.T < batch[0].T
    full = certify(robot, limits, paths[0], fast.trajectory)
    assert not full.certified and "rms" in full.worst


def test_inactive_paths_are_not_solved(robot, limits, paths, batch):
    """A batch's padding (active False) is skipped; the active paths' solutions are unchanged."""
    import jax
    import jax.numpy as jnp
    from totgc_jax import planner
    from totgc_jax.problem.grid import Grid
    from totgc_jax.solver.alm import ALMOptions

    grid = Grid.make(K, paths.shape[1] - 1)
    with jax.enable_x64(True):  # the batch's own compiled program
        run = lambda active: planner._solve_exported(robot, limits, jnp.asarray(paths), grid, ALMOptions(), True,
                                                     np.asarray(active))
        both, first = run([True, True]), run([True, False])
    assert int(first.outer_iterations[1]) == 0 and int(first.outer_iterations[0]) > 0
    np.testing.assert_array_equal(first.x[0], both.x[0])


def test_repeated_waypoint_is_a_stop(robot, limits, paths):
    W = np.stack([paths[0][0], paths[0][1], paths[0][1]])
    r = tg.plan(robot, limits, W, K)
    assert r.certified
    # the second segment shrinks to the shortest duration (1 ms): the robot stops at W[1]
    k1 = r.trajectory.waypoint_index[1]
    assert r.T - r.trajectory.t[k1] <= 2e-3
    assert np.all(np.abs(r.trajectory.qd[k1]) <= limits.acceleration_peak * 2e-3)


def test_position_limit_holds_between_nodes(robot, limits):
    """The elbow turns 0.40 rad from its limit at W[1] with 2 long intervals per segment: bounding the
    position at the nodes alone left it 0.19% past the limit at the parabola's vertex (a random path
    of benchmarks/streaming.py; the 12 of its first 1,000 paths that failed to certify all failed so)."""
    W = np.array([[2.4817, 2.2646, -1.1223, -1.1506, -1.2621, 1.1843],
                  [-1.1292, 1.4005, -2.7389, -2.1062, 2.5652, 0.2602],
                  [0.6996, -1.7786, 2.4781, -0.3024, -1.2531, -1.1941]])
    r = tg.plan(robot, limits, W, 2)
    assert r.certified, r.reason
    # at the vertex, to the solve's accuracy (a row ends within about 1e-5 of its bound), not only within
    # the certifier's tolerance
    assert r.certificate.ratios["position"][2] <= 1.0 + 1e-5


def test_float32_solve_certifies(robot, limits, paths):
    import jax.numpy as jnp

    r = tg.plan(robot, limits, paths[0], K, dtype=jnp.float32)
    assert r.certified, r.reason


def test_infeasible_rest_torque(robot, limits, paths):
    """A 2 s torque RMS limit below the gravity torque at the start pose cannot be met."""
    W = paths[0].copy()
    W[0, 1] = 0.0  # shoulder horizontal: large gravity torque
    G = np.abs(np.asarray(robot.gravity(W[0])))
    rms = dict(limits.torque_rms)
    rms["2.0"] = np.minimum(rms["2.0"], np.maximum(0.5 * G, 1e-3))
    import dataclasses

    bad = dataclasses.replace(limits, torque_rms=rms)
    r = tg.plan(robot, bad, W, K)
    assert r.status == "infeasible" and ("cannot rest at the start pose:" in r.reason or "cannot rest at the end pose:" in r.reason)
    assert r.trajectory is None and np.isnan(r.T)


def test_infeasibilities_of_a_batch_equal_those_path_by_path(robot, limits, paths):
    """The batch's check (one inverse-dynamics call for every rest pose) names for every path what the
    one-path check names: feasible paths, a waypoint outside the position limits, a non-finite waypoint,
    an end pose that a payload on the last segment makes too heavy to hold."""
    from totgc_jax.planner import infeasibilities, infeasibility
    from totgc_jax.robot.payload import load

    W = np.concatenate([paths, paths[:1], paths[:1], paths[1:]])
    W[2, 1, 2] = 4.0  # the elbow's limit is pi
    W[3, 1, 0] = np.nan
    W[4, -1, 1] = 0.0  # shoulder horizontal at the end
    heavy = load(robot, [None, tg.Payload(30.0, com=(0.0, 0.0, 0.1))], 2)
    empty, carrying = ([infeasibility(r, limits, Wp) for Wp in W] for r in (robot, heavy))
    assert infeasibilities(robot, limits, W) == empty and infeasibilities(heavy, limits, W) == carrying
    assert empty[:2] == ["", ""] and empty[4] == "" and "waypoint 1" in empty[2] and "waypoint 1" in empty[3]
    assert "cannot rest at the end pose (with its payload)" in carrying[4]


def test_waypoint_outside_position_limits_is_infeasible(robot, limits, paths):
    W = paths[0].copy()
    W[1, 2] = 4.0  # elbow limit is pi
    r = tg.plan(robot, limits, W, K)
    assert r.status == "infeasible" and "waypoint 1" in r.reason


@pytest.mark.parametrize(
    "W, message",
    [
        (np.full((3, 6), np.nan), "NaN"),
        (np.zeros((3, 5)), "joints"),
        (np.zeros((1, 6)), "at least 2"),
        (np.zeros(6), "shape"),
    ],
)
def test_bad_waypoints_raise(robot, limits, W, message):
    with pytest.raises(ValueError, match=message):
        tg.plan(robot, limits, W, K)


def test_bad_intervals_raise(robot, limits, paths):
    with pytest.raises(ValueError, match="intervals_per_segment"):
        tg.plan(robot, limits, paths[0], 1)
    with pytest.raises(ValueError, match="entries"):
        tg.plan(robot, limits, paths[0], [4, 4, 4])


def test_bad_warm_start_raises(robot, limits, paths):
    with pytest.raises(ValueError, match="warm_start"):
        tg.plan(robot, limits, paths[0], K, warm_start="coarse")


def test_optimal_time_matches_ipopt(batch, robot, limits, paths):
    """The CasADi + IPOPT formulation of the same model (exact windows) is the optimality reference."""
    from totgc_jax.baselines.ipopt import solve_ipopt

    for p, W in zip(batch.paths, paths):
        ref = solve_ipopt(robot, limits, W, K)
        assert ref.success
        assert abs(p.T - ref.T) <= 0.005 * ref.T, (p.T, ref.T)


def test_solve_from_rest_reaches_the_same_time(batch, robot, limits, paths):
    """Without the peak-only stage (warm_start=False) the solve certifies the optimum of the default."""
    r = tg.plan(robot, limits, paths[0], K, warm_start=False)
    assert r.certified and r.warm_start_iterations == 0 and batch[0].warm_start_iterations > 0
    assert abs(r.T - batch[0].T) <= 1e-3 * batch[0].T


def test_chunks_equal_one_call(robot, limits, paths, batch):
    """Chunks of one path (padded batch shape 1) give the batch's results, in order."""
    chunked = tg.plan(robot, limits, paths, K, chunk_size=1)
    assert chunked.status == batch.status
    np.testing.assert_allclose(chunked.T, batch.T, rtol=1e-7)
    seen = [idx.tolist() for idx, _ in tg.plan_chunks(robot, limits, paths, K, chunk_size=1)]
    assert seen == [[0], [1]]


SHARDED = """
import json, sys, numpy as np, jax, totgc_jax as tg
assert len(jax.local_devices()) == 4
robot = tg.load_robot("ur5")
limits = tg.Limits.default(robot, acceleration=10.0)
res = tg.plan(robot, limits, np.array(json.loads(sys.argv[1])), {K})
print(json.dumps({{"T": res.T.tolist(), "status": res.status}}))
"""


def test_sharded_over_devices_equals_one_device(paths, batch):
    """The batch axis sharded over 4 (forced host) devices: same results as one device."""
    import json
    import os
    import subprocess
    import sys

    env = dict(os.environ, JAX_PLATFORMS="cpu",
               XLA_FLAGS=f"{os.environ.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count=4".strip())
    out = subprocess.run([sys.executable, "-c", SHARDED.format(K=K), json.dumps(paths.tolist())],
                         capture_output=True, text=True, env=env, check=True)
    res = json.loads(out.stdout.strip().splitlines()[-1])
    assert res["status"] == batch.status
    np.testing.assert_allclose(res["T"], batch.T, rtol=1e-7)
