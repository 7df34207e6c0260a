"""The augmented-Lagrangian loop with its Newton inner step on an NLP with a known solution."""
import numpy as np
import pytest
import jax
import jax.numpy as jnp

from totgc_jax.solver import alm
from totgc_jax.solver.linear import DenseHessian
from totgc_jax.solver.newton import newton_minimize


def test_newton_minimises_a_nonconvex_function_from_an_indefinite_start():
    """Rosenbrock from (-1.2, 1): the shift makes the indefinite Hessian usable; reaches (1, 1)."""
    f = lambda x: (1 - x[0]) ** 2 + 100 * (x[1] - x[0] ** 2) ** 2
    with jax.enable_x64(True):
        d = lambda x: (f(x), jax.grad(f)(x), DenseHessian(jax.hessian(f)(x)), jnp.zeros(0))
        r = jax.jit(lambda x: newton_minimize(lambda z: (f(z), jnp.zeros(0)), d, x, 100, 1e-10, 1e-4))(
            jnp.asarray([-1.2, 1.0]))
        np.testing.assert_allclose(r.x, [1.0, 1.0], atol=1e-8)
        assert int(r.iterations) < 40


@pytest.mark.parametrize("penalty_width", [0.0, alm.ALMOptions().penalty_width])
def test_alm_with_newton_inner_solves_a_constrained_problem(penalty_width):
    """min x0 + x1 s.t. x0^2 + x1^2 <= 2, x0 >= -5 (inactive): optimum (-1, -1), multiplier 1/2;
    with the exact merit and with the smoothed one (the Newton step's default)."""
    with jax.enable_x64(True):
        obj = lambda x: x[0] + x[1]
        cons = lambda x, temp: jnp.stack([x[0] ** 2 + x[1] ** 2 - 2.0, -x[0] - 5.0])

        def merit(x, lam, rho, temp, width):
            p = alm.positive_part(lam + rho * cons(x, temp), rho * width if penalty_width != 0.0 else 0.0)
            return obj(x) + jnp.sum(p**2 - lam**2) / (2 * rho)

        def derivatives(x, lam, rho, temp, width):
            m = lambda z: merit(z, lam, rho, temp, width)
            return m(x), jax.grad(m)(x), DenseHessian(jax.hessian(m)(x)), cons(x, temp)

        opts = alm.ALMOptions(temperature0=1e-3, penalty_width=penalty_width)
        r = jax.jit(lambda x: alm.solve(obj, cons, derivatives, x, opts))(jnp.asarray([0.5, 0.0]))
        assert bool(r.converged)
        np.testing.assert_allclose(r.x, [-1.0, -1.0], atol=1e-5)
        np.testing.assert_allclose(r.multipliers, [0.5, 0.0], atol=1e-4)
