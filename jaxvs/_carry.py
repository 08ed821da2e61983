"""A scan's initial carry that JAX's loop rules need not iterate over.

``lax.scan``'s differentiation and batching rules find, by fixpoint, which
carries have a nonzero tangent and which are batched: they start from the
initial carry and re-process the whole loop body once more for each carry
that turns out to depend on the differentiated (or batched) inputs only
through others, e.g. the command latency queue's slots one after the other.
The closed loop's body is about 9,000 equations, and tracing the tuner's
value and gradient re-linearized it several times. `tie` makes every
float leaf of the initial carry depend on the anchors from the start, so
both fixpoints stop at (nearly) their first pass.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

__all__ = ["tie"]


def _float(x):
    return jnp.issubdtype(jnp.result_type(x), jnp.floating)


def tie(tree, *anchors):
    """``tree`` with every float leaf ``x`` as ``select(False, anchor, x)``.

    The values are ``tree``'s exactly (the anchor is never selected, so a
    non-finite anchor changes nothing, and XLA folds the select away: the
    compiled program is the same), but to JAX's tracing each leaf depends on
    the first float element of each pytree in ``anchors`` (the gains, the
    trajectory): it has a tangent where they are differentiated and is
    batched where they are. Integer and boolean leaves (frame counters,
    flags) are left as they are: batched, a counter that indexes the
    latency queue would turn its dynamic slices into gathers, and the
    program would round differently.

    Args:
        tree: a pytree (a loop state, a metrics accumulator).
        *anchors: pytrees whose first non-empty float leaf each leaf of ``tree`` is tied to.

    Returns:
        A pytree of ``tree``'s structure and values.
    """
    firsts = []
    for anchor in anchors:
        floats = [x for x in jax.tree_util.tree_leaves(anchor) if _float(x) and jnp.size(x) > 0]
        if floats:
            firsts.append(jnp.ravel(jnp.asarray(floats[0]))[0])
    if not firsts:
        return tree
    anchor = sum(firsts[1:], firsts[0])

    def one(x):
        if not _float(x):
            return x  # an integer, a flag, a PRNG key
        x = jnp.asarray(x)
        return jax.lax.select(jnp.zeros(x.shape, bool), jnp.broadcast_to(anchor.astype(x.dtype), x.shape), x)

    return jax.tree_util.tree_map(one, tree)
