"""Inner minimiser: L-BFGS with a zoom line search (optax), as one jit-able loop."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import optax
import optax.tree_utils as otu


def lbfgs_minimize(fun, x0, max_iter, gtol: float, memory_size: int = 10):
    """Minimise ``fun`` (flat vector -> scalar) from x0; stops at ``max_iter`` (may be traced) or |grad| < gtol.

    Returns (x, value, grad_norm, iterations). Runs under jit and vmap (a while
    loop: a batch runs until its slowest member stops).
    """
    opt = optax.lbfgs(memory_size=memory_size, linesearch=optax.scale_by_zoom_linesearch(max_linesearch_steps=24))
    value_and_grad = optax.value_and_grad_from_state(fun)

    def step(carry):
        x, state, k = carry
        value, grad = value_and_grad(x, state=state)
        updates, state = opt.update(grad, state, x, value=value, grad=grad, value_fn=fun)
        return optax.apply_updates(x, updates), state, k + 1

    def keep_going(carry):
        _, state, k = carry
        gnorm = otu.tree_norm(otu.tree_get(state, "grad"))
        return (k < max_iter) & ((k == 0) | ((gnorm >= gtol) & jnp.isfinite(gnorm)))

    x, state, k = jax.lax.while_loop(keep_going, step, (x0, opt.init(x0), jnp.asarray(0)))
    return x, otu.tree_get(state, "value"), otu.tree_norm(otu.tree_get(state, "grad")), k
