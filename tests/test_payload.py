"""Payloads: the merged body against Pinocchio, one payload per segment through plan, certify, the
trajectory files and the IPOPT reference, bad payloads, and dT*/d(mass) against re-solved problems."""
import dataclasses
from importlib import resources

import numpy as np
import pytest
import jax
import jax.numpy as jnp

import totgc_jax as tg
from totgc_jax import diff
from totgc_jax.robot import payload as P
from totgc_jax.robot.dynamics import inverse_dynamics64
from totgc_jax.robot.library import pinocchio_model

pin = pytest.importorskip("pinocchio")

K = 4  # intervals per segment
BOX = dict(mass=3.0, com=(0.01, -0.02, 0.08), inertia=np.array([[0.02, 0.001, 0.0], [0.001, 0.03, 0.002],
                                                                [0.0, 0.002, 0.01]]))
# home -> pick -> place (rad): the package rides on segment 2
W = np.array([[1.57, -1.2, 1.6, -1.97, -1.57, 0.0], [1.57, -0.95, 1.75, -2.37, -1.57, 0.0],
              [-0.6, -1.1, 1.7, -2.17, -1.57, 1.2]])


def _pinocchio_with_body(robot, frame, mass, com, inertia):
    model = pinocchio_model(robot)
    f = model.frames[model.getFrameId(frame)]
    model.appendBodyToJoint(f.parentJoint, pin.Inertia(mass, np.asarray(com), np.asarray(inertia)), f.placement)
    return model, model.createData()


@pytest.mark.parametrize("name, frame", [("ur5", None), ("ur5", "wrist_2_link"), ("panda", None)])
def test_with_payload_matches_pinocchio(name, frame):
    """tau, G and M of robot.with_payload equal Pinocchio's with the same body appended, to 1e-10."""
    robot = tg.load_robot(name)
    loaded = robot.with_payload(BOX["mass"], BOX["com"], BOX["inertia"], frame=frame)
    model, data = _pinocchio_with_body(robot, frame or robot.tool_frame, **BOX)
    rng = np.random.default_rng(0)
    with jax.enable_x64(True):
        for _ in range(3):
            q, qd, qdd = rng.normal(size=(3, robot.n))
            np.testing.assert_allclose(inverse_dynamics64(loaded, q, qd, qdd), pin.rnea(model, data, q, qd, qdd),
                                       atol=1e-10)
            np.testing.assert_allclose(np.asarray(loaded.inverse_dynamics(q, qd, qdd)),
                                       pin.rnea(model, data, q, qd, qdd), atol=1e-10)
            np.testing.assert_allclose(np.asarray(loaded.gravity(q)), pin.computeGeneralizedGravity(model, data, q),
                                       atol=1e-10)
            np.testing.assert_allclose(np.asarray(loaded.mass_matrix(q)), pin.crba(model, data, q), atol=1e-10)


def test_with_payload_is_differentiable_in_mass_and_com(robot):
    q, qd, qdd = np.random.default_rng(1).normal(size=(3, robot.n))
    with jax.enable_x64(True):
        tau = lambda m, c: robot.with_payload(m, c).inverse_dynamics(q, qd, qdd)
        c = jnp.asarray(BOX["com"])
        dm = jax.jacfwd(tau, argnums=0)(jnp.asarray(3.0), c)
        dc = jax.jacfwd(tau, argnums=1)(jnp.asarray(3.0), c)
        eps = 1e-6
        np.testing.assert_allclose(dm, (tau(3.0 + eps, c) - tau(3.0 - eps, c)) / (2 * eps), rtol=1e-6, atol=1e-8)
        e = jnp.array([0.0, 0.0, eps])
        np.testing.assert_allclose(dc[:, 2], (tau(3.0, c + e) - tau(3.0, c - e)) / (2 * eps), rtol=1e-6, atol=1e-6)
    # a zero payload changes nothing
    np.testing.assert_allclose(inverse_dynamics64(robot.with_payload(0.0), q, qd, qdd),
                               inverse_dynamics64(robot, q, qd, qdd), atol=1e-12)


def test_segment_torques_use_each_segments_payload(robot):
    """payload.torques (the planner's) and the trajectory's float64 torques: segment i with its payload."""
    box = tg.Payload(**BOX)
    loaded = P.load(robot, [None, box, None], 3)
    rng = np.random.default_rng(2)
    q, qd, qdd = rng.normal(size=(3, 6, 2, robot.n))  # 3 segments x 2 intervals, 2 nodes each
    with jax.enable_x64(True):
        tau = np.asarray(P.torques(loaded, q, qd, qdd))
    segments = np.repeat(np.arange(3), 2)
    ref = np.stack([inverse_dynamics64(robot.with_payload(**BOX) if s == 1 else robot, q[k], qd[k], qdd[k])
                    for k, s in enumerate(segments)])
    np.testing.assert_allclose(tau, ref, atol=1e-10)
    np.testing.assert_allclose(P.torques64(loaded, segments, q, qd, qdd), ref, atol=1e-12)


@pytest.fixture(scope="module")
def cell_limits():
    with resources.as_file(resources.files("totgc_jax") / "data" / "package_sorting_ur5_limits.json") as p:
        return tg.Limits.from_json(p)


@pytest.fixture(scope="module")
def plans(robot, cell_limits):
    """The path planned empty and planned carrying the box on segment 2."""
    payload = [None, tg.Payload(**BOX)]
    return tg.plan(robot, cell_limits, W, K), tg.plan(robot, cell_limits, W, K, payload=payload), payload


def test_payload_plan_certifies_and_is_tight(robot, cell_limits, plans):
    empty, carrying, payload = plans
    assert carrying.certified, carrying.reason
    assert carrying.trajectory.payload == tuple(payload)
    assert tg.certify(robot, cell_limits, W, carrying.trajectory).certified  # its own payload, from the trajectory
    faster = carrying.trajectory.time_scaled(robot, 0.99)
    assert faster.payload == carrying.trajectory.payload
    assert not tg.certify(robot, cell_limits, W, faster).certified
    # the empty plan breaks a torque limit once the package is on, and the loaded plan takes longer
    assert empty.certified and carrying.T > empty.T
    cert = tg.certify(robot, cell_limits, W, empty.trajectory, payload=payload)
    assert not cert.certified and cert.worst.startswith("torque")
    # the knot torque of the carrying trajectory is the loaded robot's
    tr = carrying.trajectory
    k = tr.waypoint_index[1]
    np.testing.assert_allclose(tr.tau[k], inverse_dynamics64(robot.with_payload(**BOX), tr.q[k], tr.qd[k], tr.qdd[k]),
                               atol=1e-9)


@pytest.mark.parametrize("fmt", ["npz", "csv", "json"])
def test_trajectory_files_carry_the_payload(robot, plans, tmp_path, fmt):
    tr = plans[1].trajectory
    path = tmp_path / f"traj.{fmt}"
    tr.save(path, robot=robot)
    back = tg.Trajectory.load(path)
    assert back == tr
    assert [p is None for p in back.payload] == [True, False]
    np.testing.assert_allclose(back.payload[1].inertia, BOX["inertia"])


def test_ipopt_reference_carries_the_payload(robot, cell_limits, plans):
    pytest.importorskip("casadi")
    from totgc_jax.baselines.ipopt import solve_ipopt

    _, carrying, payload = plans
    # from rest-to-rest durations: on this path IPOPT's peak-only warm start leads it to a slower local
    # optimum (T 2.76 s, the elbow at its position limit)
    ref = solve_ipopt(robot, cell_limits, W, K, payload=payload, warm_start=False)
    assert ref.success and ref.trajectory.payload == tuple(payload)
    assert tg.certify(robot, cell_limits, W, ref.trajectory).certified
    assert abs(carrying.T - ref.T) <= 1e-3 * ref.T


def test_rest_pose_holds_its_payload(robot):
    """A payload too heavy to hold at the start pose makes the path infeasible (named), not a solve."""
    limits = tg.Limits.default(robot)
    heavy = tg.Payload(60.0)
    r = tg.plan(robot, limits, W[:2], K, payload=[heavy])
    assert r.status == "infeasible" and "start pose (with its payload)" in r.reason


@pytest.mark.parametrize("payload, match", [
    ([tg.Payload(-1.0), None], "mass must be a finite number >= 0"),
    ([None, tg.Payload(float("nan"))], "mass must be a finite number >= 0"),
    ([None, None, None], "3 entries but the path has 2 segments"),
    ([tg.Payload(1.0, frame="nope"), None], "unknown frame 'nope'"),
    ([tg.Payload(1.0, inertia=-np.eye(3)), None], "non-negative principal moments"),
    ("box", "must be a Payload"),
])
def test_bad_payloads_raise(robot, payload, match):
    with pytest.raises(tg.PayloadError, match=match):
        tg.plan(robot, tg.Limits.default(robot), W, K, payload=payload)


def test_payload_json(tmp_path, robot):
    f = tmp_path / "p.json"
    f.write_text('[{"mass": 3, "com": [0, 0, 0.08], "segments": [2, 3]}, {"mass": 1, "segments": [1]}]')
    out = P.payloads_from_json(f, 3)
    assert [float(p.mass) for p in out] == [1.0, 3.0, 3.0]
    assert P.payloads_to_list(out) == [{"mass": 1.0, "com": [0.0, 0.0, 0.0], "segments": [1]},
                                       {"mass": 3.0, "com": [0.0, 0.0, 0.08], "segments": [2, 3]}]
    for text, match in [('{"mass": 3}', "no 'segments'"), ('{"mass": 3, "segments": [4]}', "segment 4 does not exist"),
                        ('{"mass": -3, "segments": [1]}', "mass must be"), ('{"mass": "3", "segments": [1]}', "numbers"),
                        ('{"mass": 3, "segments": [1], "colour": 1}', "unknown key"),
                        ('[{"mass": 3, "segments": [1]}, {"mass": 2, "segments": [1]}]', "already carries"),
                        ('{"mass": NaN, "segments": [1]}', "mass must be")]:
        f.write_text(text)
        with pytest.raises(tg.PayloadError, match=match):
            P.payloads_from_json(f, 3)


def test_optimal_time_gradient_in_payload_mass():
    """dT*/d(mass) by the envelope theorem against central differences of re-solved problems."""
    arm = tg.load_robot("ur5", joints=("shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint"))
    limits = tg.Limits.default(arm, acceleration=20.0, torque_rms={"whole": 0.25, "2.0": 0.35})
    Wa = np.random.default_rng(7).uniform(-1.5, 1.5, size=(3, arm.n))
    com = (0.0, 0.0, 0.1)
    with jax.enable_x64(True):
        T = lambda m: diff.optimal_time(arm, limits, jnp.asarray(Wa), 2, payload=[tg.Payload(m, com), None])
        m0, eps = 2.0, 2e-3
        # the re-solves under value_and_grad too: they run the programs the gradient compiled
        T_and_grad = jax.value_and_grad(T)
        g = float(T_and_grad(jnp.asarray(m0))[1])
        fd = (float(T_and_grad(jnp.asarray(m0 + eps))[0]) - float(T_and_grad(jnp.asarray(m0 - eps))[0])) / (2 * eps)
    assert fd > 0 and abs(g - fd) <= 0.02 * abs(fd), (g, fd)
