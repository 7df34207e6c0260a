"""The planner's RMS model against integrals computed in closed form."""
import numpy as np
import pytest
import jax
import jax.numpy as jnp

from totgc_jax.problem import constraints as C
from totgc_jax.baselines.ipopt import rollout
from totgc_jax.problem.grid import NODE_FRACTIONS, vertex_positions


@pytest.fixture
def x64():
    with jax.enable_x64(True):
        yield


def test_window_mean_squares_are_exact_for_quadratic_signals(x64):
    """x(t) quadratic in every cell -> x^2 quartic: interpolant exact, so every window is exact."""
    rng = np.random.default_rng(3)
    M, n, w = 7, 2, 0.55
    h = rng.uniform(0.08, 0.3, M)
    t_knots = np.concatenate([[0.0], np.cumsum(h)])
    T = t_knots[-1]
    coef = rng.normal(size=(3, n))  # x(t) = c0 + c1 t + c2 t^2 on [0, T]
    x = lambda t: coef[0] + coef[1] * t[..., None] + coef[2] * t[..., None] ** 2
    nodes = t_knots[:-1, None] + NODE_FRACTIONS[None] * h[:, None]  # (M, 9)
    rest0, restN = np.array([0.3, -1.0]), np.array([2.0, 0.5])
    ms = np.asarray(C.window_mean_squares(jnp.asarray(h), C.cells(jnp.asarray(x(nodes)) ** 2),
                                          jnp.asarray(rest0), jnp.asarray(restN), jnp.asarray(w), jnp.asarray(1e-10)))

    def F(t):  # exact integral of x^2 from 0 to t, rest outside [0, T]
        p = np.polynomial.polynomial
        out = []
        for j in range(n):
            sq = p.polypow(coef[:, j], 2)
            inside = p.polyval(np.clip(t, 0, T), p.polyint(sq))
            out.append(inside + rest0[j] ** 2 * min(t, 0.0) + restN[j] ** 2 * max(t - T, 0.0))
        return np.array(out)

    cells = np.concatenate([[0.0], np.cumsum(np.repeat(h / 2, 2))])
    b = np.append((cells[:-1, None] + np.arange(4) / 4 * np.diff(cells)[:, None]).ravel(), T)  # every node
    want = [(F(bb + w) - F(bb)) / w for bb in b] + [(F(bb) - F(bb - w)) / w for bb in b]
    np.testing.assert_allclose(ms, np.array(want), rtol=1e-10, atol=1e-12)


def test_cell_integrals_match_boole(x64):
    h = jnp.asarray([0.2, 0.4])
    xn = jnp.asarray(np.linspace(0, 1, 18).reshape(2, 9, 1))
    I = C.cell_integrals(h, C.cells(xn**2))
    assert I.shape == (4, 1)
    # x linear in every cell -> x^2 quadratic: Boole is exact
    cells = np.asarray(C.cells(xn**2))[..., 0]
    x0, x1 = np.sqrt(cells[:, 0]), np.sqrt(cells[:, -1])
    L = np.repeat(np.asarray(h) / 2, 2)
    np.testing.assert_allclose(np.asarray(I)[:, 0], L * (x0**2 + x0 * x1 + x1**2) / 3, rtol=1e-12)


def test_vertex_positions_are_the_extremes_between_knots(x64):
    """Each interval's vertex position is its position's max (or min) where the velocity changes sign."""
    rng = np.random.default_rng(3)
    h = rng.uniform(0.1, 0.5, 40)
    u = rng.uniform(1.0, 3.0, (40, 2)) * np.where(np.arange(40) % 4 < 2, 1.0, -1.0)[:, None]  # velocity oscillates
    q, qd = rollout(np.zeros(2), h, u)
    s = np.linspace(0.0, 1.0, 20001)[None, :, None] * h[:, None, None]
    dense = np.asarray(q)[:-1, None] + np.asarray(qd)[:-1, None] * s + 0.5 * u[:, None] * s**2
    turns = np.asarray(qd)[:-1] * np.asarray(qd)[1:] < 0
    extreme = np.where(u > 0, dense.min(axis=1), dense.max(axis=1))
    expected = np.where(turns, extreme, np.asarray(q)[:-1])
    assert turns.sum() >= 10
    vertex = vertex_positions(jnp.asarray(q[:-1]), jnp.asarray(qd[:-1]), jnp.asarray(u), jnp.asarray(h))
    np.testing.assert_allclose(vertex, expected, atol=1e-8)
