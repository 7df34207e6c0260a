"""Implicit differentiation (totgc_jax/diff.py) against central finite differences of re-solved problems.

One small problem shape is shared by every test (and by tests/test_torch.py), so the solve, its KKT
point and the trajectory's KKT factorisation each compile once: the UR5 with its wrist locked
(3 joints), 2 paths of 3 waypoints, 2 intervals per segment, the planner's default solver options,
float64. The limits make velocity peak, velocity RMS and torque RMS bind (checked from the
gradient itself before each comparison).
"""
import numpy as np
import pytest
import jax
import jax.numpy as jnp
import optax

import totgc_jax as tg
from totgc_jax import diff

JOINTS = ("shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint")
K = 2  # intervals per segment
EPS = 1e-3  # central-difference step: rad for waypoints, relative for limits
RTOL = 0.02  # the bound on |gradient - finite difference| / |finite difference|


@pytest.fixture(scope="module")
def arm():
    return tg.load_robot("ur5", joints=JOINTS)


@pytest.fixture(scope="module")
def limits(arm):
    return tg.Limits.default(arm, acceleration=20.0, torque_rms={"whole": 0.25, "2.0": 0.35})


@pytest.fixture(scope="module")
def paths(arm):
    return np.random.default_rng(7).uniform(-1.5, 1.5, size=(2, 3, arm.n))


def times(arm, limits, W):
    """T* of a batch of paths, re-solved (no gradient)."""
    with jax.enable_x64(True):
        return np.asarray(diff.optimal_time(arm, limits, jnp.asarray(W), K))


@pytest.fixture(scope="module")
def grads(arm, limits, paths):
    """dT*/dW (per path) and dT*/d(limits) (summed over the two paths), through tg.plan under jax.grad."""
    with jax.enable_x64(True):
        f = lambda W, L: jnp.sum(tg.plan(arm, L, W, K).T)
        T, (gW, gL) = jax.value_and_grad(f, argnums=(0, 1))(jnp.asarray(paths), limits)
    return np.asarray(gW), gL


def rel_err(a, b):
    return np.abs(a - b) / np.abs(b)


def test_plan_under_grad_returns_traced_result(arm, limits, paths, grads):
    with jax.enable_x64(True):
        seen = {}

        def f(W):
            r = tg.plan(arm, limits, W, K)
            seen["type"], seen["status"] = type(r), r.status
            return jnp.sum(r.T)

        T, g = jax.value_and_grad(f)(jnp.asarray(paths))
    assert seen["type"] is diff.DiffPlan
    assert list(np.asarray(seen["status"])) == [diff.OK, diff.OK]
    np.testing.assert_array_equal(np.asarray(g), grads[0])
    assert np.abs(grads[0]).max() > 0
    # the certified planner (concrete inputs: the ordinary path) with the same settings agrees on T*
    ref = tg.plan(arm, limits, paths, K, options=diff.GRADIENT_OPTIONS)
    assert ref.status == ["certified", "certified"]
    np.testing.assert_allclose(ref.T.sum(), float(T), rtol=1e-6)


def test_waypoint_gradient_matches_finite_differences(arm, limits, paths, grads):
    gW, _ = grads
    rng = np.random.default_rng(1)
    errs = []
    for _ in range(3):
        V = rng.normal(size=paths.shape)
        fd = (times(arm, limits, paths + EPS * V) - times(arm, limits, paths - EPS * V)) / (2 * EPS)
        errs.append(rel_err(np.einsum("bij,bij->b", gW, V), fd))
    errs = np.array(errs)
    print(f"dT*/dW directional relative errors: max {errs.max():.2e}, all {errs.ravel()}")
    assert errs.max() <= RTOL


@pytest.mark.parametrize("leaf", ["velocity_peak", "velocity_rms/whole", "torque_rms/whole"])
def test_limit_gradient_matches_finite_differences(arm, limits, paths, grads, leaf):
    """d T* / d(limit) along the limit itself (every joint scaled by 1 +- EPS), where it binds."""
    _, gL = grads

    def get(L):
        kind, _, key = leaf.partition("/")
        return getattr(L, kind)[key] if key else getattr(L, kind)

    g = np.asarray(get(gL))
    value = np.asarray(get(limits))
    assert np.abs(g).max() > 1e-3, f"{leaf} does not bind on these paths"
    T = {}
    for sign in (1, -1):
        L = jax.tree_util.tree_map(np.array, limits)
        arr = get(L)
        arr *= 1 + sign * EPS
        T[sign] = times(arm, L, paths).sum()
    fd = (T[1] - T[-1]) / (2 * EPS)
    err = rel_err(float(np.dot(g, value)), fd)
    print(f"dT*/d({leaf}) relative error {err:.2e} (gradient {np.dot(g, value):.6f}, FD {fd:.6f})")
    assert err <= RTOL


def test_limit_gradient_all_leaves_random_direction(arm, limits, paths, grads):
    _, gL = grads
    rng = np.random.default_rng(2)
    leaves, treedef = jax.tree_util.tree_flatten(limits)
    D = [rng.uniform(-1, 1, size=np.shape(a)) * np.asarray(a) for a in leaves]
    plus = jax.tree_util.tree_unflatten(treedef, [np.asarray(a) + EPS * d for a, d in zip(leaves, D)])
    minus = jax.tree_util.tree_unflatten(treedef, [np.asarray(a) - EPS * d for a, d in zip(leaves, D)])
    fd = (times(arm, plus, paths).sum() - times(arm, minus, paths).sum()) / (2 * EPS)
    an = sum(float(np.dot(np.asarray(g), d)) for g, d in zip(jax.tree_util.tree_leaves(gL), D))
    assert rel_err(an, fd) <= RTOL


def test_vmap_of_grad_and_forward_mode_equal_batched_grad(arm, limits, paths, grads):
    """vmap over single paths (folded into the batch solve: same compiled programs) and jacfwd."""
    gW, _ = grads
    with jax.enable_x64(True):
        g = jax.vmap(jax.grad(lambda W: tg.plan(arm, limits, W, K).T))(jnp.asarray(paths))
        J = jax.jacfwd(lambda W: tg.plan(arm, limits, W, K).T)(jnp.asarray(paths))  # (B, B, N+1, n)
    np.testing.assert_allclose(np.asarray(g), gW, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(np.einsum("bbij->bij", np.asarray(J)), gW, rtol=1e-9, atol=1e-12)
    assert np.abs(np.asarray(J)[0, 1]).max() == 0 and np.abs(np.asarray(J)[1, 0]).max() == 0  # independent paths


def test_float32_inputs_are_solved_in_float64(arm, limits, paths, grads):
    """The contract's one-liner with x64 off: W is float32, the solve (as tg.plan's) runs in float64."""
    W32 = jnp.asarray(paths, jnp.float32)
    g = jax.grad(lambda W: jnp.sum(tg.plan(arm, limits, W, K).T))(W32)
    assert g.dtype == jnp.float32
    np.testing.assert_allclose(np.asarray(g), grads[0], rtol=1e-4, atol=1e-5)

    def knot_times(W):
        return jnp.sum(tg.plan(arm, limits, W, K).trajectory.t)

    g32 = jax.grad(knot_times)(W32)
    with jax.enable_x64(True):  # at the same (float32-rounded) waypoints: a re-solve moves at solver tolerance
        g64 = jax.grad(knot_times)(jnp.asarray(np.asarray(W32), jnp.float64))
    # the float32 gradient's round-off: 0.8e-3 and 1.05e-3 of (0.1 + |g64|) with two solvers whose T agree to 1e-8
    np.testing.assert_allclose(np.asarray(g32), np.asarray(g64), rtol=2e-3, atol=2e-4)


def test_unconverged_solve_gives_nan_gradient_and_status(arm, limits, paths):
    """A waypoint outside the position limits: the solve cannot converge; its path's gradient is NaN."""
    bad = jax.tree_util.tree_map(np.array, limits)
    bad.position_lower[0] = paths[0, :, 0].min() + 0.2  # path 0's waypoint is below it, path 1's are not
    assert np.all(paths[1, :, 0] > bad.position_lower[0])
    with jax.enable_x64(True):
        seen = {}

        def f(W, L):
            r = tg.plan(arm, L, W, K)
            seen["status"] = r.status
            return jnp.sum(r.T)

        gW, gL = jax.grad(f, argnums=(0, 1))(jnp.asarray(paths), bad)
    status = np.asarray(seen["status"])
    assert status[0] == diff.NOT_CONVERGED and diff.status_name(status[0]) == "not_converged"
    assert status[1] == diff.OK
    gW = np.asarray(gW)
    assert np.isnan(gW[0]).all() and np.isfinite(gW[1]).all()
    assert np.isnan(np.asarray(gL.velocity_peak)).all()  # a limit's gradient sums both paths


def _trajectory_vjp(arm, limits, W, free="nan"):
    def outputs(W):
        tr = tg.plan(arm, limits, W, K).get_trajectory(free)
        return tr.t, tr.q, tr.qd, tr.tau

    return jax.vjp(outputs, W)


def test_trajectory_gradient_matches_finite_differences(arm, limits, paths):
    """Knot times, q, qd and tau of every joint against central differences of re-solved problems.

    On these paths the active constraints determine the whole trajectory (no free direction). The
    knot outputs are strongly curved in W, so the step is smaller than for T* (1e-4 rad)."""
    eps = 1e-4
    rng = np.random.default_rng(3)
    with jax.enable_x64(True):
        W0 = jnp.asarray(paths)
        assert list(np.asarray(diff.plan(arm, limits, W0, K).free_directions())) == [0, 0]
        out, vjp = _trajectory_vjp(arm, limits, W0)
        V = rng.normal(size=paths.shape)
        plus, minus = (diff.solve_differentiable(arm, limits, W0 + s * eps * V, K) for s in (1, -1))
        errs = {}
        for k, name in enumerate(["t", "q", "qd", "tau"]):
            C = rng.normal(size=out[k].shape)
            cot = tuple(jnp.asarray(C) if i == k else jnp.zeros_like(o) for i, o in enumerate(out))
            (g,) = vjp(cot)
            an = np.einsum("bij,bij->b", np.asarray(g), V)
            d = (np.asarray(getattr(plus, name)) - np.asarray(getattr(minus, name))) / (2 * eps)
            fd = np.sum((C * d).reshape(2, -1), axis=1)
            errs[name] = rel_err(an, fd)
    print("trajectory gradient relative errors:", {k: np.round(v, 6).tolist() for k, v in errs.items()})
    assert max(e.max() for e in errs.values()) <= RTOL


def test_trajectory_gradient_is_nan_along_free_directions(arm, paths):
    """With the default limits fewer constraints bind: some joints' motion is not unique at the
    optimum. Their gradient is NaN ("nan", default); "hold" keeps those directions fixed instead.
    The optimal time and the knot times stay determined."""
    limits = tg.Limits.default(arm, acceleration=20.0)  # same structure: same compiled programs
    with jax.enable_x64(True):
        W0 = jnp.asarray(paths)
        free = np.asarray(diff.plan(arm, limits, W0, K).free_directions())
        assert free.max() > 0
        out, vjp = _trajectory_vjp(arm, limits, W0)
        _, vjp_hold = _trajectory_vjp(arm, limits, W0, "hold")
        zero = [jnp.zeros_like(o) for o in out]
        (g_t,) = vjp((jnp.ones_like(out[0]), *zero[1:]))
        cot_q = (zero[0], jnp.ones_like(out[1]), *zero[2:])
        (g_q,), (g_q_hold,) = vjp(cot_q), vjp_hold(cot_q)
    assert np.isfinite(np.asarray(g_t)).all()
    g_q = np.asarray(g_q)
    for b in range(2):
        assert np.isnan(g_q[b]).all() == (free[b] > 0)
    assert np.isfinite(np.asarray(g_q_hold)).all()


def test_gradient_descent_on_via_point_lowers_T(arm, limits, paths):
    """optax Adam on the interior waypoint (endpoints fixed); every step certified by tg.plan."""
    W = np.array(paths)
    opt = optax.adam(0.05)
    via = jnp.asarray(W[:, 1:-1])
    state = opt.init(via)
    history = []
    with jax.enable_x64(True):
        f = lambda v: jnp.sum(tg.plan(arm, limits, jnp.concatenate([W[:, :1], v, W[:, -1:]], axis=1), K).T)
        for _ in range(4):
            W_now = np.concatenate([W[:, :1], np.asarray(via), W[:, -1:]], axis=1)
            cert = tg.plan(arm, limits, W_now, K, options=diff.GRADIENT_OPTIONS)  # the solver of the gradients
            assert cert.status == ["certified", "certified"]
            history.append(cert.T.sum())
            g = jax.grad(f)(via)
            updates, state = opt.update(g, state)
            via = optax.apply_updates(via, updates)
    print("T* (sum of both paths) per step:", np.round(history, 4))
    assert history[-1] < history[0] - 0.01


def test_bad_warm_start_raises_under_grad(arm, limits, paths):
    """The differentiable path names a bad warm_start before it traces the solve."""
    with jax.enable_x64(True), pytest.raises(ValueError, match="warm_start must be True or False"):
        jax.grad(lambda W: jnp.sum(tg.plan(arm, limits, W, K, warm_start="full").T))(jnp.asarray(paths))
