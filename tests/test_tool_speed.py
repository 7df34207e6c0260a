"""The tool-speed limit: point velocity against Pinocchio, the limits JSON entry, planned and certified."""
import dataclasses

import numpy as np
import pytest
import jax

import totgc_jax as tg
from totgc_jax.robot.dynamics import point_velocity, point_velocity64
from totgc_jax.robot.library import pinocchio_model

pin = pytest.importorskip("pinocchio")

K = 4
W = np.array([[1.57, -1.2, 1.6, -1.97, -1.57, 0.0], [1.57, -0.95, 1.75, -2.37, -1.57, 0.0],
              [-0.6, -1.1, 1.7, -2.17, -1.57, 1.2]])
POINT = (0.02, -0.01, 0.12)


@pytest.mark.parametrize("name, frame", [("ur5", None), ("ur5", "forearm_link"), ("panda", None), ("xarm7", None)])
def test_point_velocity_matches_pinocchio(name, frame):
    robot = tg.load_robot(name)
    frame = frame or robot.tool_frame
    model = pinocchio_model(robot)
    data = model.createData()
    fid = model.getFrameId(frame)
    rng = np.random.default_rng(3)
    for _ in range(3):
        q, qd = rng.normal(size=(2, robot.n))
        pin.forwardKinematics(model, data, q, qd)
        pin.updateFramePlacements(model, data)
        v = pin.getFrameVelocity(model, data, fid, pin.LOCAL_WORLD_ALIGNED)
        ref = v.linear + np.cross(v.angular, data.oMf[fid].rotation @ np.asarray(POINT))
        np.testing.assert_allclose(point_velocity64(robot, q, qd, frame, POINT), ref, atol=1e-12)
        with jax.enable_x64(True):
            np.testing.assert_allclose(np.asarray(point_velocity(robot, q, qd, frame, POINT)), ref, atol=1e-12)


def _with_tool(limits, **kw):
    d = limits.to_dict()
    d["tool_speed"] = kw
    return tg.Limits.from_dict(d)


def test_limits_json_entry(robot, tmp_path):
    limits = tg.Limits.default(robot)
    lt = _with_tool(limits, peak=[None, 0.25], point=list(POINT), frame="tool0")
    np.testing.assert_array_equal(lt.tool_speed.peak, [np.inf, 0.25])
    lt.to_json(tmp_path / "l.json")
    back = tg.Limits.from_json(tmp_path / "l.json")
    assert back.to_dict()["tool_speed"] == {"peak": [None, 0.25], "point": list(POINT), "frame": "tool0"}
    for kw, match in [(dict(peak=-1.0), "> 0"), (dict(peak=0.5, point=[0, 0]), "3 finite numbers"),
                      (dict(peak="fast"), "number"), (dict(peak=[None, None]), "unlimited on every segment"),
                      (dict(point=[0, 0, 0]), "needs a 'peak'"), (dict(peak=0.5, speed=1), "unknown key")]:
        with pytest.raises(tg.LimitsError, match=match):
            _with_tool(limits, **kw)
    with pytest.raises(tg.LimitsError, match="'flange' is not a frame of robot 'ur5'"):
        _with_tool(limits, peak=0.5, frame="flange").validate(robot)
    with pytest.raises(tg.LimitsError, match="3 values but the path has 2 segments"):
        tg.plan(robot, _with_tool(limits, peak=[0.5, 0.5, 0.5]), W, K)


@pytest.fixture(scope="module")
def planned(robot):
    """The path planned with a tool-speed limit on its second segment only, and without one."""
    limits = tg.Limits.default(robot, acceleration=10.0)
    lt = dataclasses.replace(limits, tool_speed=tg.ToolSpeed([None, 0.3], point=POINT))
    return limits, lt, tg.plan(robot, limits, W, K), tg.plan(robot, lt, W, K)


def test_tool_speed_plan_certifies_and_is_tight(robot, planned):
    limits, lt, free, slow = planned
    assert slow.certified, slow.reason
    assert 0.99 < slow.certificate.tool_speed <= 1.001
    assert slow.certificate.worst.startswith("tool speed") or slow.certificate.worst_ratio > 0.999
    faster = slow.trajectory.time_scaled(robot, 0.99)
    cert = tg.certify(robot, lt, W, faster)
    assert not cert.certified and cert.tool_speed > 1.005
    # the unlimited plan breaks the limit on segment 2, and is faster
    assert free.certified and free.T < slow.T
    assert tg.certify(robot, lt, W, free.trajectory).tool_speed > 1.1
    # the first segment is not slowed: its speed may exceed 0.3 m/s
    tr = slow.trajectory
    k = np.arange(tr.waypoint_index[1])
    v = point_velocity64(robot, tr.q[k], tr.qd[k], robot.tool_frame, POINT)
    assert np.linalg.norm(v, axis=-1).max() > 0.3 * 1.05
