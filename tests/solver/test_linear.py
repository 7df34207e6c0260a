"""The Newton step's solves of H + shift I for a Hessian of overlapping blocks plus a low-rank term,
against the dense matrix they stand for."""
import numpy as np
import jax
import jax.numpy as jnp

from totgc_jax.problem import hessian, nlp
from totgc_jax.problem.grid import Grid
from totgc_jax.solver.linear import BlockHessian, DenseHessian


def _blocks(layout, rng, rank):
    s = layout.segment_size
    A = rng.normal(size=(layout.grid.N, s, s))
    return jnp.asarray(A @ np.swapaxes(A, 1, 2) / s), jnp.asarray(rng.normal(size=(rank, layout.size)))


def test_block_solve_equals_the_dense_solve():
    """A path's pattern (segments' durations and accelerations their own, the waypoint velocities shared,
    the rest velocities fixed), 4 segments, a rank-5 term: the same solution as a dense Cholesky solve,
    for positive-definite and indefinite blocks (a shift that fails for the blocks' sum fails here too)."""
    layout = nlp.Layout(Grid.make(2, 4), 2)
    rng = np.random.default_rng(0)
    with jax.enable_x64(True):
        B, G = _blocks(layout, rng, 5)
        b = jnp.asarray(rng.normal(size=layout.size))
        for blocks, shift in ((B, 1e-6), (B - 0.2 * jnp.eye(layout.segment_size), 2.0)):
            H = BlockHessian(blocks, G, hessian._pattern(layout))
            dense = DenseHessian(H.matrix() - G.T @ G)  # without the low-rank term: its factor decides ok
            d, ok = H.solve(shift, b)
            assert bool(ok) == bool(dense.solve(shift, b)[1]) is True
            np.testing.assert_allclose(d, DenseHessian(H.matrix()).solve(shift, b)[0], rtol=1e-10, atol=1e-12)
            np.testing.assert_allclose((H.matrix() + shift * jnp.eye(layout.size)) @ d, b, atol=1e-10)
        indefinite = BlockHessian(B - 0.2 * jnp.eye(layout.segment_size), G, hessian._pattern(layout))
        assert not bool(indefinite.solve(1e-6, b)[1])


def test_block_solve_of_one_segment():
    """One segment: no shared entries (both waypoint velocities fixed at rest)."""
    layout = nlp.Layout(Grid.make(3, 1), 2)
    rng = np.random.default_rng(1)
    with jax.enable_x64(True):
        B, G = _blocks(layout, rng, 3)
        H = BlockHessian(B, G, hessian._pattern(layout))
        b = jnp.asarray(rng.normal(size=layout.size))
        np.testing.assert_allclose(H.solve(1e-3, b)[0], DenseHessian(H.matrix()).solve(1e-3, b)[0], rtol=1e-10)
