"""The CasADi RNEA matches Pinocchio's."""
import numpy as np
import pytest

ca = pytest.importorskip("casadi")
pin = pytest.importorskip("pinocchio")

from totgc_jax.baselines.casadi_dynamics import inverse_dynamics_casadi, inverse_dynamics_function
from totgc_jax.robot import load_robot, pinocchio_model


@pytest.mark.parametrize("name", ["ur5", "panda"])
def test_rnea_matches_pinocchio(name):
    robot = load_robot(name)
    model = pinocchio_model(robot)
    data = model.createData()
    rnea = inverse_dynamics_function(robot)
    rng = np.random.default_rng(0)
    lo = np.maximum(robot.position_lower, -np.pi)
    hi = np.minimum(robot.position_upper, np.pi)
    worst = 0.0
    for _ in range(200):
        q = rng.uniform(lo, hi)
        qd = rng.uniform(-3.0, 3.0, robot.n)
        qdd = rng.uniform(-10.0, 10.0, robot.n)
        ref = pin.rnea(model, data, q, qd, qdd)
        tau = np.asarray(rnea(q, qd, qdd)).ravel()
        worst = max(worst, np.max(np.abs(tau - ref)) / max(np.max(np.abs(ref)), 1.0))
    assert worst <= 1e-10


def test_numeric_input_and_shape_check():
    robot = load_robot("ur5")
    model = pinocchio_model(robot)
    q, qd, qdd = np.full(6, 0.3), np.full(6, -0.5), np.full(6, 2.0)
    tau = np.asarray(inverse_dynamics_casadi(robot, q, qd, qdd)).ravel()
    np.testing.assert_allclose(tau, pin.rnea(model, model.createData(), q, qd, qdd), rtol=1e-12, atol=1e-12)
    with pytest.raises(ValueError, match="length 6"):
        inverse_dynamics_casadi(robot, ca.SX.sym("q", 5), qd, qdd)
