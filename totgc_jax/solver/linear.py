"""The Newton step's linear algebra: solves of (H + shift I) x = b by Cholesky factors.

A Hessian is an object with ``solve(shift, b) -> (x, ok)``, ``ok`` false where H + shift I is not
positive definite (x is then not finite). Two kinds:

- `DenseHessian`: a matrix (n, n), one dense Cholesky factor.
- `BlockHessian`: overlapping diagonal blocks plus a low-rank term, ``H = sum_i E_i B_i E_i^T +
  G^T G``, each block's entries split into its own (no other block reads them) and shared ones
  (the waypoint velocities between a path's segments, each shared by two neighbouring blocks): its
  own entries are eliminated block by block (one small Cholesky factor each), the shared ones by
  the block-tridiagonal Schur complement, and the low-rank term by the Sherman-Morrison-Woodbury
  formula (the capacitance matrix I + G M^-1 G^T, positive definite whenever M = H - G^T G + shift I
  is). So ``ok`` is that of M: a shift that makes M positive definite.
"""
from __future__ import annotations

import dataclasses
import functools
from typing import NamedTuple

import numpy as np
import jax
import jax.numpy as jnp


def _cho_solve(L, b):
    return jax.scipy.linalg.cho_solve((L, True), b)


def _finite(*arrays):
    return functools.reduce(jnp.logical_and, [jnp.all(jnp.isfinite(a)) for a in arrays])


class DenseHessian(NamedTuple):
    H: jax.Array  # (n, n)

    def solve(self, shift, b):
        """(H + shift I)^-1 b for b (n,), and whether H + shift I is positive definite."""
        L = jnp.linalg.cholesky(self.H + shift * jnp.eye(self.H.shape[0], dtype=self.H.dtype))
        return _cho_solve(L, b), _finite(L)


@dataclasses.dataclass(frozen=True)
class BlockPattern:
    """Where the blocks sit: ``index`` (K, s) is the position of every block entry in a vector of
    ``size`` + 1 entries, the last one a fixed zero; the block-local entries a <= k < b, ``shared`` =
    (a, b), are shared along a chain: the first half with the block before, the second half with the
    block after (the first block's first half and the last block's second half point to the fixed
    zero: a path's rest velocities). The other entries of every block are its own: no two blocks, and no
    shared entry, point to them. Hashable (static under jit)."""

    index: tuple  # (K, s) nested tuples of ints
    shared: tuple  # (a, b) block-local range, b - a even
    size: int

    @staticmethod
    def make(index: np.ndarray, shared: tuple, size: int) -> "BlockPattern":
        return BlockPattern(tuple(map(tuple, np.asarray(index).tolist())), tuple(map(int, shared)), int(size))

    def own(self, x, axis):
        """The blocks' own entries of x along ``axis`` (block-local positions outside ``shared``)."""
        a, b = self.shared
        take = lambda lo, hi: jax.lax.slice_in_dim(x, lo, hi, axis=axis)
        return jnp.concatenate([take(0, a), take(b, x.shape[axis])], axis=axis)

    @functools.cached_property
    def order(self):
        """(size,) the variables in block order: every block's own ones (block by block), then the shared
        ones along the chain; and (size,) its inverse."""
        index, (a, b) = np.asarray(self.index), self.shared
        half = (b - a) // 2
        left, right = index[:, a:a + half], index[:, a + half:b]
        assert (left[0] == self.size).all() and (right[-1] == self.size).all() and (right[:-1] == left[1:]).all()
        order = np.concatenate([np.concatenate([index[:, :a], index[:, b:]], axis=1).ravel(), right[:-1].ravel()])
        assert np.array_equal(np.sort(order), np.arange(self.size)), "own entries shared or missing"
        return order.astype(np.int32), np.argsort(order).astype(np.int32)


def _chain(t):
    """(K, 2q, ...) halves of every block's shared entries -> (K - 1, q, ...) summed at the shared entries
    between block k and k + 1 (the second half of block k, the first of block k + 1)."""
    q = t.shape[1] // 2
    return t[:-1, q:] + t[1:, :q]


def _unchain(x):
    """(K - 1, q, ...) shared entries -> (K, 2q, ...) each block's two halves, zero at the chain's ends."""
    ext = jnp.pad(x, [(1, 1)] + [(0, 0)] * (x.ndim - 1))
    return jnp.concatenate([ext[:-1], ext[1:]], axis=1)


@functools.partial(jax.tree_util.register_dataclass, data_fields=["blocks", "low_rank"], meta_fields=["pattern"])
@dataclasses.dataclass(frozen=True)
class BlockHessian:
    """H = sum_i E_i blocks[i] E_i^T + low_rank^T low_rank (size, size), ``pattern`` placing the blocks."""

    blocks: jax.Array  # (K, s, s)
    low_rank: jax.Array  # (r, size)
    pattern: BlockPattern

    def matrix(self):
        """H as a dense matrix (size, size)."""
        size = self.pattern.size
        index = np.asarray(self.pattern.index)
        H = jnp.zeros((size + 1, size + 1), self.blocks.dtype).at[index[:, :, None], index[:, None, :]].add(self.blocks)
        return H[:size, :size] + self.low_rank.T @ self.low_rank

    def solve(self, shift, b):
        """(H + shift I)^-1 b for b (size,), and whether M = H - G^T G + shift I is positive definite."""
        pat, (lo, hi) = self.pattern, self.pattern.shared
        B, G, dt = self.blocks, self.low_rank, self.blocks.dtype
        K, q = B.shape[0], (hi - lo) // 2
        A = pat.own(pat.own(B, 1), 2) + shift * jnp.eye(B.shape[1] - 2 * q, dtype=dt)  # (K, p, p) own x own
        C = pat.own(B[:, :, lo:hi], 1)  # (K, p, 2q) own x shared
        LA = jnp.linalg.cholesky(A)
        X = jax.vmap(_cho_solve)(LA, C)  # A^-1 C
        E = B[:, lo:hi, lo:hi] - jnp.swapaxes(C, 1, 2) @ X  # (K, 2q, 2q): each block's part of the Schur complement
        # the Schur complement on the K - 1 shared groups, block tridiagonal: group k's diagonal block from
        # blocks k and k + 1, the block between groups k and k + 1 from block k + 1
        diag = E[:-1, q:, q:] + E[1:, :q, :q]
        up = E[1:, :q, q:]  # the last one, past the chain's end, meets a zero row of eye(K - 1, K - 1, 1)
        S = jnp.einsum("kl,kab->kalb", jnp.eye(K - 1, dtype=dt), diag)
        S_up = jnp.einsum("kl,kab->kalb", jnp.eye(K - 1, K - 1, 1, dtype=dt), up)
        S = (S + S_up + jnp.transpose(S_up, (2, 3, 0, 1))).reshape((K - 1) * q, (K - 1) * q)
        LS = jnp.linalg.cholesky(S + shift * jnp.eye(S.shape[0], dtype=dt))
        # M^-1 [b, G^T] in one pass, then Woodbury: (M + G^T G)^-1 b = v - Z (I + G Z)^-1 G v
        VZ = _solve_blocks(pat, LA, C, X, LS, jnp.concatenate([b[:, None], G.T], axis=1))
        v, Z = VZ[:, 0], VZ[:, 1:]
        LK = jnp.linalg.cholesky(jnp.eye(G.shape[0], dtype=dt) + G @ Z)
        return v - Z @ _cho_solve(LK, G @ v), _finite(LA, LS)


def _solve_blocks(pattern: BlockPattern, LA, C, X, LS, b):
    """M^-1 b for b (size, r), M = H - G^T G + shift I, from `BlockHessian.solve`'s factors: every block's
    own entries eliminated, the Schur system on the shared ones solved, then back-substituted."""
    order, unorder = pattern.order
    (K, p, _), q, r = LA.shape, (pattern.shared[1] - pattern.shared[0]) // 2, b.shape[1]
    b = b[order]
    w = jax.vmap(_cho_solve)(LA, b[:K * p].reshape(K, p, r))  # (K, p, r)
    xs = _cho_solve(LS, b[K * p:] - _chain(jnp.swapaxes(C, 1, 2) @ w).reshape((K - 1) * q, r))
    x_own = w - X @ _unchain(xs.reshape(K - 1, q, r))
    return jnp.concatenate([x_own.reshape(K * p, r), xs])[unorder]
