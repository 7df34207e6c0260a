"""Tests of totgc_jax.limits: JSON format, defaults, validation, rest and position checks, pytree."""
import json
from dataclasses import replace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import totgc_jax as tg
from totgc_jax.limits import check_positions, check_rest_feasible, rms_key


@pytest.fixture(scope="module")
def ur5():
    return tg.load_robot("ur5")


def small(**rms) -> tg.Limits:
    """A 2-joint Limits; keyword ``velocity_rms`` / ``torque_rms`` override the RMS dicts."""
    return tg.Limits(
        position_lower=[-1.0, -2.0],
        position_upper=[1.0, 2.0],
        velocity_peak=[3.0, 4.0],
        acceleration_peak=[10.0, 20.0],
        torque_peak=[100.0, 50.0],
        velocity_rms=rms.get("velocity_rms", {"whole": [1.0, 2.0], "2.0": [2.0, 3.0], "0.5": [2.5, 3.5]}),
        torque_rms=rms.get("torque_rms", {"whole": [50.0, 25.0], "10": [80.0, 40.0]}),
    )


def assert_same(a: tg.Limits, b: tg.Limits) -> None:
    la, ta = jax.tree_util.tree_flatten(a)
    lb, tb = jax.tree_util.tree_flatten(b)
    assert ta == tb
    for x, y in zip(la, lb):
        assert np.asarray(x).dtype == np.float64 and np.array_equal(x, y)


def test_fields_are_float64_and_keys_canonical():
    lim = small()
    assert lim.position_lower.dtype == np.float64 and lim.n == 2
    assert list(lim.velocity_rms) == ["whole", "0.5", "2.0"]
    assert list(lim.torque_rms) == ["whole", "10.0"]
    assert lim.windows("velocity") == (0.5, 2.0) and lim.windows("torque") == (10.0,)
    assert [rms_key(k) for k in ("whole", "2", 0.5, "1e1")] == ["whole", "2.0", "0.5", "10.0"]


@pytest.mark.parametrize("key", ["-1", "0", "inf", "nan", "two", ""])
def test_bad_rms_key(key):
    with pytest.raises(tg.LimitsError, match="rms key"):
        small(velocity_rms={key: [1.0, 1.0]})


def test_duplicate_window_key():
    with pytest.raises(tg.LimitsError, match="twice"):
        small(torque_rms={"2": [1.0, 1.0], "2.0": [1.0, 1.0]})


def test_json_round_trip(tmp_path):
    lim = small()
    path = tmp_path / "limits.json"
    lim.to_json(path)
    back = tg.Limits.from_json(path)
    assert_same(lim, back)
    d = json.loads(path.read_text())
    assert set(d["velocity"]["rms"]) == {"whole", "0.5", "2.0"} and set(d["torque"]["rms"]) == {"whole", "10.0"}
    assert all(isinstance(x, float) for x in d["torque"]["peak"])


def test_json_round_trip_without_rms(tmp_path, ur5):
    lim = tg.Limits.default(ur5, velocity_rms={}, torque_rms={"3.5": 0.7})
    d = lim.to_dict()
    assert "rms" not in d["velocity"] and list(d["torque"]["rms"]) == ["3.5"]
    lim.to_json(tmp_path / "l.json")
    assert_same(lim, tg.Limits.from_json(tmp_path / "l.json"))
    assert_same(lim, tg.Limits.from_dict(json.loads(json.dumps(d))))


def test_default_matches_urdf(ur5):
    lim = tg.Limits.default(ur5)
    lim.validate(ur5)
    np.testing.assert_array_equal(lim.position_lower, ur5.position_lower)
    np.testing.assert_array_equal(lim.position_upper, ur5.position_upper)
    np.testing.assert_array_equal(lim.velocity_peak, [3.15, 3.15, 3.15, 3.2, 3.2, 3.2])
    np.testing.assert_array_equal(lim.torque_peak, [150.0, 150.0, 150.0, 28.0, 28.0, 28.0])
    np.testing.assert_array_equal(lim.acceleration_peak, np.full(6, 10.0))
    np.testing.assert_allclose(lim.velocity_rms["whole"], 0.6 * lim.velocity_peak)
    np.testing.assert_allclose(lim.velocity_rms["2.0"], 0.85 * lim.velocity_peak)
    np.testing.assert_allclose(lim.torque_rms["whole"], 0.6 * lim.torque_peak)
    np.testing.assert_allclose(lim.torque_rms["2.0"], 0.8 * lim.torque_peak)
    custom = tg.Limits.default(ur5, acceleration=np.arange(1.0, 7.0), torque_rms={"whole": 0.5, "1": 0.9})
    np.testing.assert_array_equal(custom.acceleration_peak, np.arange(1.0, 7.0))
    assert list(custom.torque_rms) == ["whole", "1.0"]
    np.testing.assert_allclose(custom.torque_rms["1.0"], 0.9 * lim.torque_peak)
    assert tg.Limits.default(ur5, velocity_rms={}, torque_rms={}).peak_only().to_dict() == lim.peak_only().to_dict()


def test_default_rejects_bad_fraction(ur5):
    with pytest.raises(tg.LimitsError, match=r"URDF of 'ur5'.*torque rms \(2.0 s window\).*exceeds the torque peak"):
        tg.Limits.default(ur5, torque_rms={"2.0": 1.5})
    with pytest.raises(tg.LimitsError, match="acceleration must be a scalar or one value per joint"):
        tg.Limits.default(ur5, acceleration=[1.0, 2.0])


def test_scaled_peaks_and_peak_only():
    lim = small()
    half = lim.scaled_peaks(0.5)
    np.testing.assert_array_equal(half.velocity_peak, [1.5, 2.0])
    np.testing.assert_array_equal(half.acceleration_peak, [5.0, 10.0])
    np.testing.assert_array_equal(half.torque_peak, [50.0, 25.0])
    np.testing.assert_array_equal(half.position_upper, lim.position_upper)
    assert half.velocity_rms.keys() == lim.velocity_rms.keys()
    bare = lim.peak_only()
    assert bare.velocity_rms == {} and bare.torque_rms == {} and bare.windows("torque") == ()
    bare.validate()
    kept = lim.peak_only(keep_structure=True)
    assert kept.velocity_rms.keys() == lim.velocity_rms.keys() and kept.torque_rms.keys() == lim.torque_rms.keys()
    for k in lim.torque_rms:
        np.testing.assert_array_equal(kept.torque_rms[k], lim.torque_peak)
    for k in lim.velocity_rms:
        np.testing.assert_array_equal(kept.velocity_rms[k], lim.velocity_peak)
    kept.validate()


@pytest.mark.parametrize(
    "field, value, message",
    [
        ("velocity_peak", [3.0], "velocity peak has 1 values but position lower has 2"),
        ("torque_peak", [[1.0, 2.0]], r"torque peak must be one value per joint, got shape \(1, 2\)"),
        ("torque_peak", ["a", "b"], "torque peak must be a list of numbers"),
        ("acceleration_peak", [10.0, np.nan], "acceleration peak of joint 1 is nan: limits must be finite"),
        ("position_upper", [np.inf, 2.0], "position upper of joint 0 is inf: limits must be finite"),
        ("torque_peak", [100.0, 0.0], r"torque peak of joint 1 is 0.0: it must be > 0"),
        ("velocity_peak", [-3.0, 4.0], r"velocity peak of joint 0 is -3.0: it must be > 0"),
        ("velocity_rms", {"2.0": [1.0, -1.0]}, r"velocity rms \(2.0 s window\) of joint 1 is -1.0: it must be > 0"),
        ("torque_rms", {"whole": [1.0, 2.0, 3.0]}, r"torque rms \(whole trajectory\) has 3 values"),
        ("position_lower", [-1.0, 2.0], "position lower 2.0 is not below position upper 2.0 at joint 1"),
        ("velocity_rms", {"whole": [3.5, 1.0]}, r"velocity rms \(whole trajectory\) 3.5 exceeds the velocity peak 3.0 at joint 0"),
        ("torque_rms", {"5": [10.0, 60.0]}, r"torque rms \(5.0 s window\) 60.0 exceeds the torque peak 50.0 at joint 1"),
    ],
)
def test_validate_errors(field, value, message):
    with pytest.raises(tg.LimitsError, match=message):
        replace(small(), **{field: value}).validate()


def test_validate_names_robot_joints(ur5):
    lim = tg.Limits.default(ur5)
    over = replace(lim, torque_rms={"whole": lim.torque_peak * [0.5, 0.5, 1.2, 0.5, 0.5, 0.5]})
    with pytest.raises(tg.LimitsError, match="exceeds the torque peak 150.0 at joint 'elbow_joint'"):
        over.validate(ur5)
    with pytest.raises(tg.LimitsError, match="limits are for 2 joints but robot 'ur5' has 6"):
        small().validate(ur5)


def test_from_dict_structure_errors():
    good = small().to_dict()
    missing = {k: v for k, v in good.items() if k != "acceleration"}
    with pytest.raises(tg.LimitsError, match=r"limits is missing 'acceleration' \(required: .*rms entries are optional\)"):
        tg.Limits.from_dict(missing)
    with pytest.raises(tg.LimitsError, match="torque is missing 'peak'"):
        tg.Limits.from_dict({**good, "torque": {"rms": good["torque"]["rms"]}})
    with pytest.raises(tg.LimitsError, match="unknown key.*'rms'.*in acceleration"):
        tg.Limits.from_dict({**good, "acceleration": {"peak": [1.0, 1.0], "rms": {}}})
    with pytest.raises(tg.LimitsError, match="unknown key.*'jerk'.*in limits"):
        tg.Limits.from_dict({**good, "jerk": {"peak": [1.0, 1.0]}})
    with pytest.raises(tg.LimitsError, match="velocity rms must map 'whole' or window lengths"):
        tg.Limits.from_dict({**good, "velocity": {"peak": [3.0, 4.0], "rms": [1.0, 2.0]}})
    with pytest.raises(tg.LimitsError, match="torque peak must be a list of numbers"):
        tg.Limits.from_dict({**good, "torque": {"peak": ["a", 1.0]}})
    with pytest.raises(tg.LimitsError, match=r"acceleration peak must be one value per joint, got shape \(\)"):
        tg.Limits.from_dict({**good, "acceleration": {"peak": 3.0}})
    with pytest.raises(tg.LimitsError, match="limits must be a JSON object"):
        tg.Limits.from_dict([1, 2])


def test_from_json_errors_name_file(tmp_path):
    with pytest.raises(tg.LimitsError, match="limits file .*nope.json: cannot be read"):
        tg.Limits.from_json(tmp_path / "nope.json")
    broken = tmp_path / "broken.json"
    broken.write_text('{"position": ')
    with pytest.raises(tg.LimitsError, match="limits file .*broken.json: not valid JSON"):
        tg.Limits.from_json(broken)
    bad = tmp_path / "bad.json"
    d = small().to_dict()
    d["torque"]["peak"] = [100.0, -1.0]
    bad.write_text(json.dumps(d))
    with pytest.raises(tg.LimitsError, match=r"limits file .*bad.json: torque peak of joint 1 is -1.0"):
        tg.Limits.from_json(bad)


def test_check_rest_feasible(ur5):
    horizontal = np.zeros(6)  # shoulder lift 0: upper arm horizontal, |G| ~ 59 N m at the shoulder
    upright = np.array([0.0, -np.pi / 2, 0.0, -np.pi / 2, 0.0, 0.0])
    lim = tg.Limits.default(ur5)
    check_rest_feasible(ur5, lim, np.stack([horizontal, upright]))
    check_rest_feasible(ur5, lim, horizontal)
    weak = lim.torque_rms["2.0"].copy()
    weak[1] = 40.0
    low_window = replace(lim, torque_rms={**lim.torque_rms, "2.0": weak})
    check_rest_feasible(ur5, low_window, upright[None])
    with pytest.raises(
        tg.LimitsError,
        match=r"cannot rest at pose 1: gravity torque 59.1\d* N m at joint 'shoulder_lift_joint' "
        r"exceeds its torque rms \(2.0 s window\) 40 N m",
    ):
        check_rest_feasible(ur5, low_window, np.stack([upright, horizontal]))
    low_peak = replace(lim.peak_only(), torque_peak=np.where(np.arange(6) == 1, 50.0, lim.torque_peak))
    with pytest.raises(tg.LimitsError, match="at joint 'shoulder_lift_joint' exceeds its torque peak 50 N m"):
        check_rest_feasible(ur5, low_peak, horizontal)
    with pytest.raises(tg.LimitsError, match=r"rest poses must have shape \(k, 6\)"):
        check_rest_feasible(ur5, lim, np.zeros((2, 5)))


def test_check_rest_feasible_ignores_whole_rms(ur5):
    lim = tg.Limits.default(ur5, torque_rms={"whole": 0.2})  # 30 N m < |G| ~ 59 N m at the shoulder
    check_rest_feasible(ur5, lim, np.zeros(6))


def test_check_rest_feasible_leaves_x64_as_it_was(ur5):
    before = jax.config.jax_enable_x64
    check_rest_feasible(ur5, tg.Limits.default(ur5), np.zeros((1, 6)))
    assert jax.config.jax_enable_x64 == before
    if not before:
        assert jnp.ones(1).dtype == jnp.float32


def test_check_positions(ur5):
    lim = small()
    W = np.array([[0.0, 0.0], [1.0, -2.0], [0.5, 1.5]])
    check_positions(lim, W)
    check_positions(lim, np.stack([W, -W]))
    W_bad = W.copy()
    W_bad[2, 1] = 2.5
    with pytest.raises(tg.LimitsError, match=r"waypoint 2: joint 1 position 2.5 is outside its limits \[-2.0, 2.0\]"):
        check_positions(lim, W_bad)
    with pytest.raises(tg.LimitsError, match="path 1, waypoint 2: joint 1 position 2.5"):
        check_positions(lim, np.stack([W, W_bad]))
    W_nan = W.copy()
    W_nan[0, 0] = np.nan
    with pytest.raises(tg.LimitsError, match="waypoint 0: joint 0 position nan"):
        check_positions(lim, W_nan)
    with pytest.raises(tg.LimitsError, match=r"waypoints must have shape"):
        check_positions(lim, np.zeros((3, 3)))
    W6 = np.zeros((2, 6))
    W6[1, 2] = 4.0
    with pytest.raises(tg.LimitsError, match="waypoint 1: joint 'elbow_joint' position 4.0"):
        check_positions(tg.Limits.default(ur5), W6, ur5)


def test_grad_through_limits():
    lim = small()
    g = jax.grad(lambda L: jnp.sum(L.torque_peak * 2.0) + jnp.sum(L.velocity_rms["2.0"] ** 2))(lim)
    assert isinstance(g, tg.Limits)
    np.testing.assert_allclose(g.torque_peak, [2.0, 2.0])
    np.testing.assert_allclose(g.velocity_rms["2.0"], [4.0, 6.0])
    np.testing.assert_allclose(g.velocity_rms["whole"], 0.0)
    assert list(g.velocity_rms) == list(lim.velocity_rms)
    doubled = jax.jit(lambda L, s: L.scaled_peaks(s))(lim, 2.0)
    np.testing.assert_allclose(doubled.torque_peak, [200.0, 100.0])
    assert len(jax.tree_util.tree_leaves(lim)) == 5 + 3 + 2
