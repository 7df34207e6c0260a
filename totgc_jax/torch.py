"""PyTorch layer around the differentiable planner (``totgc_jax.diff``).

``TOTGCLayer(robot, limits, ...)`` is a ``torch.nn.Module`` whose forward takes waypoints as a
torch tensor (B, N+1, n) (or one path (N+1, n)) and returns the optimal time T* (B,) (a scalar
for one path), and, with ``return_trajectory=True``, the knot trajectory too. The solve runs in
JAX (float64 by default); tensors cross by a NumPy bridge on the CPU (a CUDA tensor is copied to
the host and the gradient copied back to its device). The backward pass is the JAX VJP of the
implicit differentiation in ``totgc_jax.diff``: the envelope theorem for T*, the implicit
function theorem on the KKT system for the trajectory. Nothing is differentiated through the
solver's iterations.

A path whose solve did not converge, or whose KKT residual is too large, gets NaN gradients;
``layer.last_status`` (NumPy int array, ``totgc_jax.diff.STATUS_NAMES``) and
``layer.last_diagnostics`` describe the last forward call. The trajectory returned is the solver's
model trajectory, not certified: certify a result you keep with ``totgc_jax.plan``.

This module imports torch; ``import totgc_jax`` does not import this module.
"""
from __future__ import annotations

from typing import NamedTuple, Optional, Sequence, Union

import numpy as np
import jax
import jax.numpy as jnp
import torch

from . import diff
from .limits import Limits
from .robot.model import Robot
from .solver import alm

__all__ = ["TOTGCLayer", "Trajectory"]


class Trajectory(NamedTuple):
    """Knot trajectory as torch tensors, named and shaped as `totgc_jax.Trajectory` (leading axis B for a batch)."""

    t: torch.Tensor  # (M+1,) s
    q: torch.Tensor  # (M+1, n)
    qd: torch.Tensor  # (M+1, n)
    qdd: torch.Tensor  # (M, n)
    tau: torch.Tensor  # (M, n) at the left end of each interval


def _to_jax(x: torch.Tensor, dtype):
    return jnp.asarray(x.detach().to("cpu", torch.float64).numpy(), dtype)


def _to_torch(a, like: torch.Tensor) -> torch.Tensor:
    return torch.from_numpy(np.array(a, dtype=np.float64)).to(device=like.device, dtype=like.dtype)


class _Plan(torch.autograd.Function):
    """W -> (T, t, q, qd, qdd, tau) with the JAX VJP as backward."""

    @staticmethod
    def forward(ctx, W, layer):
        x64 = layer.jax_dtype == jnp.float64
        with jax.enable_x64(x64):
            Wj = _to_jax(W, layer.jax_dtype)
            holder = {}

            def fn(Wj):
                p = diff.plan(layer.robot, layer.limits, Wj, layer.intervals_per_segment,
                              warm_start=layer.warm_start, options=layer.options)
                holder["diagnostics"] = jax.tree_util.tree_map(jax.lax.stop_gradient, p.diagnostics)
                out = (p.T,)
                if layer.return_trajectory:
                    tr = p.get_trajectory(layer.free)
                    out += (tr.t, tr.q, tr.qd, tr.qdd, tr.tau)
                return out

            if layer.requires_vjp:
                out, vjp = jax.vjp(fn, Wj)
                ctx.vjp = vjp
            else:
                out, ctx.vjp = fn(Wj), None
            diagnostics = jax.device_get(holder["diagnostics"])
        layer.last_diagnostics = diagnostics
        layer.last_status = np.atleast_1d(np.asarray(diagnostics.status))
        ctx.x64, ctx.jax_dtype, ctx.like = x64, layer.jax_dtype, W
        ctx.shapes = [o.shape for o in out]
        return tuple(_to_torch(o, W) for o in out)

    @staticmethod
    def backward(ctx, *grads):
        if ctx.vjp is None:
            raise RuntimeError("TOTGCLayer: forward ran without gradient tracking (requires_vjp was False)")
        with jax.enable_x64(ctx.x64):
            cot = tuple(jnp.zeros(s, ctx.jax_dtype) if g is None else _to_jax(g, ctx.jax_dtype)
                        for g, s in zip(grads, ctx.shapes))
            (gW,) = ctx.vjp(cot)
            gW = jax.device_get(gW)
        return _to_torch(gW, ctx.like), None


class TOTGCLayer(torch.nn.Module):
    """Optimal time T* (and optionally the trajectory) of waypoints W, differentiable in W.

    Args:
        robot: the `Robot`, as for ``totgc_jax.plan`` (fixed: not a parameter of the module).
        limits: the `Limits`, as for ``totgc_jax.plan`` (fixed).
        intervals_per_segment: intervals per segment, an int or one per segment, as for ``totgc_jax.plan``.
        return_trajectory: forward returns ``(T, Trajectory)`` instead of T.
        free: how the trajectory's gradient treats directions in which the optimum is not unique
            (``"nan"`` or ``"hold"``, see ``totgc_jax.diff.DiffPlan.get_trajectory``).
        options: solver options (``totgc_jax.solver.alm.ALMOptions``).
        warm_start: start from the peak-only problem, as for ``totgc_jax.plan``.
        dtype: ``torch.float64`` (default) runs the solve in float64; ``torch.float32`` in float32.

    Forward: waypoints W (B, N+1, n) in rad -> T* (B,) in s, or (N+1, n) -> a scalar; tensors
    of any float dtype and device, outputs in W's dtype and device. With
    ``return_trajectory=True``: ``(T, Trajectory)``, the knot arrays t (M+1,) s, q, qd (M+1, n),
    qdd, tau (M, n), each with the leading axis B for a batch. Gradients: docs/gradients.md. ``last_status`` / ``last_diagnostics`` hold the
    solver status of the last call.
    """

    def __init__(self, robot: Robot, limits: Limits, intervals_per_segment: Union[int, Sequence[int]] = 10, *,
                 return_trajectory: bool = False, free: str = "nan", options: alm.ALMOptions = diff.GRADIENT_OPTIONS,
                 warm_start: bool = True, dtype: torch.dtype = torch.float64):
        super().__init__()
        if free not in diff.FREE_MODES:
            raise ValueError(f"free must be one of {diff.FREE_MODES}, got {free!r}")
        if dtype not in (torch.float64, torch.float32):
            raise ValueError(f"dtype must be torch.float64 or torch.float32, got {dtype}")
        limits.validate(robot)
        self.robot, self.limits = robot, limits
        self.intervals_per_segment = intervals_per_segment
        self.return_trajectory = return_trajectory
        self.free = free
        self.options = options
        self.warm_start = warm_start
        self.jax_dtype = jnp.float64 if dtype == torch.float64 else jnp.float32
        self.requires_vjp = True
        self.last_status: Optional[np.ndarray] = None
        self.last_diagnostics: Optional[diff.Diagnostics] = None

    def forward(self, W: torch.Tensor):
        if not torch.is_tensor(W):
            raise TypeError(f"waypoints must be a torch tensor, got {type(W).__name__}")
        if W.ndim not in (2, 3) or W.shape[-1] != self.robot.n:
            raise ValueError(f"waypoints must have shape (B, N+1, {self.robot.n}) or (N+1, {self.robot.n}), "
                             f"got {tuple(W.shape)}")
        if not torch.all(torch.isfinite(W)):
            raise ValueError("waypoints contain NaN or inf")
        self.requires_vjp = torch.is_grad_enabled() and W.requires_grad
        out = _Plan.apply(W, self)
        if self.return_trajectory:
            return out[0], Trajectory(*out[1:])
        return out[0]

    def extra_repr(self) -> str:
        return (f"robot={self.robot.name!r}, n={self.robot.n}, intervals_per_segment={self.intervals_per_segment}, "
                f"return_trajectory={self.return_trajectory}")
