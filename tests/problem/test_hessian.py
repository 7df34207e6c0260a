"""The structured merit derivatives (problem/hessian.py) against dense AD: the value and gradient of the
merit, and the Hessian of the model the structured one stands for."""
import numpy as np
import pytest
import jax
import jax.numpy as jnp

import dataclasses

import totgc_jax as tg
from totgc_jax.robot.payload import load, torques
from totgc_jax.problem import constraints as C
from totgc_jax.problem import hessian, nlp
from totgc_jax.problem.grid import Grid
from totgc_jax.solver import alm


def _problem(robot, limits, seed=0):
    rng = np.random.default_rng(seed)
    W = jnp.asarray(rng.uniform(-1.0, 1.0, (3, robot.n)))
    layout = nlp.Layout(Grid.make(3, 2), robot.n)
    d0 = nlp.initial_durations(W, limits)
    x = jnp.asarray(rng.normal(size=layout.size) * 0.3)
    return layout, W, d0, x, rng


@pytest.fixture(scope="module")
def arm():
    """The ur5's first three joints (the structure is the same for any n; compiles take half as long)."""
    return tg.load_robot("ur5", joints=("shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint"))


def _model_merit(layout, x0, W, d0, robot, limits, temp, lam, rho, width):
    """The merit, and the merit whose Hessian the structured one is: the node torques linear in the
    node states and the RMS rows linear in the interval lengths, both around x0."""
    m = layout.grid.m
    st0 = nlp.states(layout, x0, W, d0, limits)
    accel = lambda st: jnp.broadcast_to(st.u[:, None], st.q.shape)
    tau0, tau_tangent = jax.linearize(lambda q, qd, a: torques(robot, q, qd, a), st0.q, st0.qd, accel(st0))
    rest = nlp.rest_torques(robot, W)

    def rms_of(qd2, tau2, dur):
        return nlp.rms_values(st0._replace(h=jnp.repeat(dur / m, m)), qd2, tau2, rest, limits, temp)

    _, rms_in_durations = jax.linearize(lambda d: rms_of(st0.qd**2, tau0**2, d), st0.durations)

    def merit(x):
        g = nlp.constraint_values(layout, x, W, d0, robot, limits, temp)
        return nlp.objective(layout, x, W, d0, limits) + jnp.sum(
            alm.positive_part(lam + rho * g, rho * width) ** 2 - lam**2) / (2 * rho)

    def model(x):
        st = nlp.states(layout, x, W, d0, limits)
        tau = tau0 + tau_tangent(st.q - st0.q, st.qd - st0.qd, accel(st) - accel(st0))
        g = [nlp.peak_values(st, tau, limits, robot)]
        if nlp.has_rms(limits):
            g.append(rms_of(st.qd**2, tau**2, st0.durations) + rms_in_durations(st.durations - st0.durations))
        g = jnp.concatenate(g)
        return nlp.objective(layout, x, W, d0, limits) + jnp.sum(
            alm.positive_part(lam + rho * g, rho * width) ** 2 - lam**2) / (2 * rho)

    return merit, model


@pytest.mark.parametrize("rms, cell, width", [(False, False, 0.0), (True, True, 0.01)])
def test_merit_derivatives_equal_dense_ad(arm, rms, cell, width):
    """Value and gradient equal those of the merit by AD, and the Hessian equals jax.hessian of the model
    (``_model_merit``), with active peak rows and the exact max(0, .) (``width`` 0), or with active peak
    and RMS rows, a payload on the first segment and a tool-speed limit on the second (its rows active),
    and max(0, .) smoothed (``width`` > 0)."""
    robot = arm
    limits = tg.Limits.default(robot, acceleration=20.0, velocity_rms={"whole": 0.5, "2.0": 0.6},
                               torque_rms={"whole": 0.1, "0.5": 0.15})
    if not rms:
        limits = limits.peak_only()
    if cell:
        robot = load(robot, [tg.Payload(4.0, com=(0.01, 0.0, 0.1), inertia=np.diag([0.02, 0.03, 0.01])), None], 2)
        limits = dataclasses.replace(limits, tool_speed=tg.ToolSpeed([None, 0.2], point=(0.0, 0.05, 0.1)))
    with jax.enable_x64(True):
        layout, W, d0, x, rng = _problem(robot, limits)
        temp, rho = 0.05, 10.0
        g_of = lambda x: nlp.constraint_values(layout, x, W, d0, robot, limits, temp)
        lam = jnp.asarray(np.abs(rng.normal(size=jax.eval_shape(g_of, x).shape[0])) * 8.0)

        @jax.jit
        def everything(x):  # one program: each jit would compile the shared pieces again
            merit, model = _model_merit(layout, x, W, d0, robot, limits, temp, lam, rho, width)
            out = dict(zip(("value", "grad", "H", "rows"), hessian.merit_derivatives(
                layout, x, W, d0, robot, limits, temp, lam, rho, 10_000, width=width)))
            out["H"] = out["H"].matrix()
            out.update(g=g_of(x), merit=merit(x), model=model(x), merit_grad=jax.grad(merit)(x),
                       model_H=jax.hessian(model)(x))
            if cell:
                out["tool"] = nlp.tool_speed_values(robot, nlp.states(layout, x, W, d0, limits), limits)
            return out

        r = everything(x)
        active = lam + rho * r["g"] > 0
        assert int(active.sum()) >= 5 and (not rms or bool(active[-2 * (8 * 6 + 1) * robot.n:].any()))
        if cell:
            tool = r["tool"]
            assert tool.shape == (6 * 9,) and bool(jnp.any(tool[27:] > 0)) and bool(jnp.all(tool[:27] < 0))
        grad, H, Hm = r["grad"], r["H"], r["model_H"]
        np.testing.assert_allclose(r["value"], r["merit"], rtol=1e-12)
        np.testing.assert_allclose(r["rows"], r["g"], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(r["model"], r["merit"], rtol=1e-12)
        np.testing.assert_allclose(grad, r["merit_grad"], atol=1e-11 * float(jnp.max(jnp.abs(grad))))
        np.testing.assert_allclose(H, Hm, atol=1e-11 * float(jnp.max(jnp.abs(Hm))))


def test_rms_weight_zero_is_the_peak_only_problem(arm):
    """With the RMS rows weighted 0 (the Newton step's warm-start stage) the merit's value, gradient and
    Hessian are those of the peak-only problem, whatever the RMS rows' multipliers."""
    limits = tg.Limits.default(arm, acceleration=20.0, velocity_rms={"whole": 0.5},
                               torque_rms={"whole": 0.1, "0.5": 0.15})
    peak = limits.peak_only()
    with jax.enable_x64(True):
        layout, W, d0, x, rng = _problem(arm, limits)
        rows = lambda lim, **kw: (lambda x: nlp.constraint_values(layout, x, W, d0, arm, lim, 0.05, **kw))
        n_peak, m = (jax.eval_shape(rows(lim), x).shape[0] for lim in (peak, limits))
        lam = jnp.asarray(np.abs(rng.normal(size=m)) * 8.0)
        dense = lambda r: r[:2] + (r[2].matrix(),) + r[3:]
        off, ref, g = jax.jit(lambda x: (
            dense(hessian.merit_derivatives(layout, x, W, d0, arm, limits, 0.05, lam, 10.0, 64, rms_weight=0.0)),
            dense(hessian.merit_derivatives(layout, x, W, d0, arm, peak, 0.05, lam[:n_peak], 10.0, 64)),
            rows(limits, rms_weight=0.0)(x)))(x)
        rms_lam = jnp.sum(lam[n_peak:] ** 2) / (2 * 10.0)  # max(0, lam)^2 - lam^2 of the switched-off rows: 0
        np.testing.assert_allclose(off[0], ref[0], rtol=1e-12, atol=1e-12 * float(rms_lam))
        np.testing.assert_allclose(off[3], g, rtol=1e-12, atol=1e-12)
        for a, b in zip(off[1:3], ref[1:3]):
            np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12 * float(jnp.max(jnp.abs(b))))
        assert bool(jnp.all(g[n_peak:] == 0.0)) and bool(jnp.any(g[:n_peak] != 0.0))


def test_rms_row_equals_the_row_of_rms_constraints(robot):
    limits = tg.Limits.default(robot, velocity_rms={"whole": 0.5, "2.0": 0.6}, torque_rms={"whole": 0.1, "0.5": 0.15})
    rng = np.random.default_rng(1)
    M, n = 6, robot.n
    with jax.enable_x64(True):
        h = jnp.asarray(rng.uniform(0.1, 0.5, M))
        qd2, tau2 = jnp.asarray(rng.uniform(0, 4, (M, 9, n))), jnp.asarray(rng.uniform(0, 1e3, (M, 9, n)))
        r0, r1 = jnp.asarray(rng.uniform(0, 10, n)), jnp.asarray(rng.uniform(0, 10, n))
        g = C.rms_constraints(limits, h, qd2, tau2, r0, r1, 0.05)

        def row(r):
            torque, j = C.rms_row_signal(limits, M, r)
            x2 = jnp.where(torque, tau2[..., j], qd2[..., j])
            return C.rms_row(limits, h, x2, jnp.where(torque, r0[j], 0.0), jnp.where(torque, r1[j], 0.0), 0.05, r)

        rows = jax.jit(jax.vmap(row))(jnp.arange(g.shape[0]))
        np.testing.assert_allclose(rows, g, atol=1e-12)


def test_segment_states_hit_the_waypoints(robot):
    limits = tg.Limits.default(robot)
    with jax.enable_x64(True):
        layout, W, d0, x, _ = _problem(robot, limits)
        q, qd = nlp.knots(nlp.states(layout, x, W, d0, limits))
        np.testing.assert_allclose(q[layout.grid.waypoint_index], W, atol=1e-12)
        np.testing.assert_allclose(qd[jnp.asarray([0, -1])], 0.0, atol=1e-12)


def test_decode_in_numpy_equals_decode_in_jax(robot):
    """The planner's float64 rebuild decodes in NumPy (nlp.decode with xp=numpy): the same durations,
    waypoint velocities and projected accelerations as under JAX."""
    limits = tg.Limits.default(robot)
    with jax.enable_x64(True):
        layout, W, d0, x, _ = _problem(robot, limits)
        ours = nlp.decode(layout, np.asarray(x), np.asarray(W), np.asarray(d0), limits, np)
        ref = jax.jit(nlp.decode, static_argnums=0)(layout, x, W, d0, limits)
    for a, b in zip(ours, ref):
        assert isinstance(a, np.ndarray) and a.dtype == np.float64
        np.testing.assert_allclose(a, b, rtol=1e-13, atol=1e-13 * float(np.max(np.abs(b))))


@pytest.mark.parametrize("size, k", [(40, 40), (1000, 64), (38_017, 64), (38_017, 1)])
def test_largest_rows_are_those_of_top_k(size, k):
    """hessian._largest (top_k over the blocks with the largest maxima) picks the k largest entries, ties too."""
    rng = np.random.default_rng(size)
    for t in (rng.normal(size=size), np.round(rng.normal(size=size), 1)):  # the second with many ties
        picked = np.asarray(jax.jit(lambda t: hessian._largest(t, k))(jnp.asarray(t)))
        assert len(set(picked.tolist())) == k
        np.testing.assert_array_equal(np.sort(t[picked]), np.sort(t)[-k:])
