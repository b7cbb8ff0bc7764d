"""Conditionals for lanes that advance together under `jax.vmap`.

`jax.vmap` turns a `lax.cond` whose predicate differs between lanes into a
`select`: every lane computes both branches at every step. `lane_cond`
keeps the conditional on a predicate shared by the whole batch (some lane
needs the costly branch) and selects lane by lane inside it, so a branch
that most steps of most lanes skip (the controller's free-flight march, the
contact times of a step without events, the solver's restart after a jump)
is still skipped whenever no lane needs it. Each lane gets exactly what
`lax.cond` gives it alone; outside `jax.vmap` it is `lax.cond` with one
`select` more, which is why the solve uses it only for batched lanes
(`run_lanes(..., mode="vmap")`), leaving the single-run program unchanged.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import jax.tree_util as jtu

from . import _diffrax_compat


def lane_cond(pred, true_fun, false_fun, *operands):
    """`lax.cond(pred, true_fun, false_fun, *operands)` for each lane of a
    `jax.vmap` batch, computing `true_fun` only when some lane's `pred` holds.

    `pred`: a boolean scalar (per lane); the branches return pytrees of one
    structure, as for `lax.cond`.
    """

    def both(*ops):
        return jtu.tree_map(
            lambda a, b: jnp.where(pred, a, b), true_fun(*ops), false_fun(*ops)
        )

    return jax.lax.cond(_diffrax_compat.unvmap_any(pred), both, false_fun, *operands)
