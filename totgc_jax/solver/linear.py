"""The Newton step's linear algebra: Cholesky factors of H + delta I and solves with them.

A Hessian is an object with ``factor(shift) -> Factor``; a Factor has ``ok`` (the factor exists:
H + shift I is positive definite) and ``solve(b)``. Two kinds:

- `DenseHessian`: a matrix (n, n), one dense Cholesky factor.
- `BlockHessian`: overlapping diagonal blocks plus a low-rank term, ``H = sum_i E_i B_i E_i^T +
  G^T G``, each block's entries split into its own (no other block reads them) and shared ones
  (the waypoint velocities between a path's segments): its own entries are eliminated block by
  block (one small Cholesky factor each), the shared ones by the dense Schur complement, and the
  low-rank term by the Sherman-Morrison-Woodbury formula (the capacitance matrix I + G M^-1 G^T,
  positive definite whenever M = H - G^T G + shift I is). So ``ok`` is that of M: a shift that
  makes M positive definite.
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


class DenseFactor(NamedTuple):
    L: jax.Array  # (n, n) lower Cholesky factor of H + shift I (NaN where it does not exist)

    @property
    def ok(self):
        return _finite(self.L)

    def solve(self, b):
        return _cho_solve(self.L, b)


class DenseHessian(NamedTuple):
    H: jax.Array  # (n, n)

    def factor(self, shift) -> DenseFactor:
        return DenseFactor(jnp.linalg.cholesky(self.H + shift * jnp.eye(self.H.shape[0], dtype=self.H.dtype)))

    def matrix(self):
        return self.H


@dataclasses.dataclass(frozen=True)
class BlockPattern:
    """Where the blocks sit: ``index`` (K, s) is the position of every block entry in a vector of
    ``size`` + 1 entries, the last one a fixed zero that a block entry may point to (a path's rest
    velocities); ``shared`` the block-local positions of the entries other blocks may share. The
    other entries of every block are its own: no two blocks, and no shared entry, point to them.
    Hashable (static under jit)."""

    index: tuple  # (K, s) nested tuples of ints
    shared: tuple  # ints, block-local positions
    size: int

    @staticmethod
    def make(index: np.ndarray, shared, size: int) -> "BlockPattern":
        return BlockPattern(tuple(map(tuple, np.asarray(index).tolist())), tuple(int(k) for k in shared), int(size))

    @functools.cached_property
    def arrays(self):
        """(own local positions (p,), own global positions (K, p), shared global positions (K, q), the
        Schur system's position of every shared entry (K, q), its global positions (c,)); the Schur system
        has c + 1 entries, the last one the fixed zero."""
        index = np.asarray(self.index)
        own = np.setdiff1d(np.arange(index.shape[1]), self.shared)
        g_own, g_shared = index[:, own], index[:, list(self.shared)]
        shared_vars = np.unique(g_shared[g_shared != self.size])
        assert len(np.unique(g_own)) == g_own.size and not np.isin(g_own, g_shared).any() and (g_own < self.size).all()
        schur = np.where(g_shared == self.size, len(shared_vars), np.searchsorted(shared_vars, g_shared))
        return own, g_own, g_shared, schur, shared_vars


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

    def factor(self, shift) -> "BlockFactor":
        own, _, _, schur, shared_vars = self.pattern.arrays
        shared = np.asarray(self.pattern.shared)
        B, G, dt = self.blocks, self.low_rank, self.blocks.dtype
        A = B[:, own[:, None], own] + shift * jnp.eye(len(own), dtype=dt)  # (K, p, p) own x own
        C = B[:, own[:, None], shared]  # (K, p, q) own x shared
        LA = jnp.linalg.cholesky(A)
        X = jax.vmap(_cho_solve)(LA, C)  # A^-1 C
        c = len(shared_vars)
        S = jnp.zeros((c + 1, c + 1), dt).at[schur[:, :, None], schur[:, None, :]].add(
            B[:, shared[:, None], shared] - jnp.einsum("kpa,kpb->kab", C, X))
        LS = jnp.linalg.cholesky(S[:c, :c] + shift * jnp.eye(c, dtype=dt))  # the fixed zero's row and column dropped
        Z = _solve_blocks(self.pattern, LA, C, X, LS, G.T)  # M^-1 G^T (size, r)
        LK = jnp.linalg.cholesky(jnp.eye(G.shape[0], dtype=dt) + G @ Z)
        return BlockFactor(LA, C, X, LS, G, Z, LK, self.pattern)


def _solve_blocks(pattern: BlockPattern, LA, C, X, LS, b):
    """M^-1 b for b (size, r), M = H - G^T G + shift I from the factors of `BlockHessian.factor`: every
    block's own entries eliminated, the Schur system on the shared ones solved, then back-substituted."""
    _, g_own, _, schur, shared_vars = pattern.arrays
    c = len(shared_vars)
    w = jax.vmap(_cho_solve)(LA, b[g_own])  # (K, p, r)
    coupling = jnp.zeros((c + 1,) + b.shape[1:], b.dtype).at[schur].add(jnp.einsum("kpa,kpr->kar", C, w))
    xs = _cho_solve(LS, b[shared_vars] - coupling[:c])
    xs_ext = jnp.concatenate([xs, jnp.zeros((1,) + b.shape[1:], b.dtype)])  # the fixed zero
    x_own = w - jnp.einsum("kpa,kar->kpr", X, xs_ext[schur])
    return jnp.zeros_like(b).at[g_own].set(x_own).at[shared_vars].set(xs)


@functools.partial(jax.tree_util.register_dataclass, data_fields=["LA", "C", "X", "LS", "G", "Z", "LK"],
                   meta_fields=["pattern"])
@dataclasses.dataclass(frozen=True)
class BlockFactor:
    """The factors of `BlockHessian.factor`: of every block's own part (LA), of the Schur complement on
    the shared entries (LS), and of the low-rank term's capacitance matrix I + G M^-1 G^T (LK)."""

    LA: jax.Array  # (K, p, p)
    C: jax.Array  # (K, p, q) the blocks' own x shared parts
    X: jax.Array  # (K, p, q) LA's solve of C
    LS: jax.Array  # (c, c)
    G: jax.Array  # (r, size) the low-rank term
    Z: jax.Array  # (size, r) M^-1 G^T
    LK: jax.Array  # (r, r)
    pattern: BlockPattern

    @property
    def ok(self):
        return _finite(self.LA, self.LS)

    def solve(self, b):
        """(H + shift I)^-1 b for b (size,)."""
        v = _solve_blocks(self.pattern, self.LA, self.C, self.X, self.LS, b[:, None])[:, 0]
        return v - self.Z @ _cho_solve(self.LK, self.G @ v)
