"""The one place where pidjax uses diffrax or equinox beyond their public API.

pidjax runs on two stacks (see README, "Install"): diffrax 0.6 / equinox 0.11
on Python 3.10-3.11 and diffrax >= 0.7.2 / equinox >= 0.13.8 on Python >=
3.12. Three needs have no public API on at least one of them:

- the while loops of an adjoint's solve (`diffrax._adjoint._inner_loop` and
  `_outer_loop`, called through `AbstractAdjoint._loop`): forward mode on
  diffrax 0.6, which has no `diffrax.ForwardMode`, and the small checkpoint
  buffer of the sample-writing loop in `CheckpointAdjoint`;
- `equinox.internal.nondifferentiable_backward`, which turns JAX's generic
  reverse-mode error into one that says what to pass;
- the integer code of a `diffrax.RESULTS` item and the names of all items
  (`EnumerationItem._value`, `Enumeration._name_to_item`);
- `equinox.internal.unvmap_any` / `unvmap_all`, a predicate reduced over
  every `jax.vmap` batch axis (the batched lanes' conditionals,
  `pidjax._controller.lane_cond`).

Each is wrapped here, checked once at import (`_check`), and exercised on
both stacks by tests/test_compat.py. A diffrax or equinox release that
changes them fails at import with a message naming the versions, instead of
deep inside a trace.
"""

from __future__ import annotations

import functools as ft
import re

import diffrax
import equinox as eqx
import equinox.internal as eqxi
from diffrax import _adjoint as _dfx_adjoint

DIFFRAX_VERSION = tuple(int(p) for p in re.findall(r"\d+", diffrax.__version__)[:3])
EQUINOX_VERSION = tuple(int(p) for p in re.findall(r"\d+", eqx.__version__)[:3])

# diffrax >= 0.7 has a public forward-mode adjoint.
HAS_FORWARD_MODE = hasattr(diffrax, "ForwardMode")


def _check():
    missing = [
        name
        for name, ok in (
            ("diffrax._adjoint._inner_loop", hasattr(_dfx_adjoint, "_inner_loop")),
            ("diffrax._adjoint._outer_loop", hasattr(_dfx_adjoint, "_outer_loop")),
            ("diffrax.AbstractAdjoint._loop", hasattr(diffrax.AbstractAdjoint, "_loop")),
            (
                "equinox.internal.nondifferentiable_backward",
                hasattr(eqxi, "nondifferentiable_backward"),
            ),
            ("diffrax.RESULTS._name_to_item", hasattr(diffrax.RESULTS, "_name_to_item")),
            ("equinox.internal.unvmap_any", hasattr(eqxi, "unvmap_any")),
            ("equinox.internal.unvmap_all", hasattr(eqxi, "unvmap_all")),
            ("RESULTS item ._value", hasattr(diffrax.RESULTS.successful, "_value")),
        )
        if not ok
    ]
    if DIFFRAX_VERSION < (0, 6, 0) or missing:
        raise ImportError(
            f"pidjax supports diffrax 0.6.x (Python < 3.12) and >= 0.7.2 with "
            f"equinox 0.11.x / >= 0.13.8; found diffrax {diffrax.__version__}, "
            f"equinox {eqx.__version__}, which lacks {missing or 'nothing'} "
            "(see pidjax/_diffrax_compat.py)"
        )


_check()


def forward_mode_loop(adjoint, **kwargs):
    """The solve's loop as plain `lax.while_loop`s, which `jax.jvp` traces
    through (forward-mode differentiation); `kwargs` are those of
    `AbstractAdjoint.loop`. diffrax >= 0.7: `diffrax.ForwardMode().loop`."""
    if HAS_FORWARD_MODE:
        return diffrax.ForwardMode().loop(**kwargs)
    for k in ("throw", "passed_solver_state", "passed_controller_state"):
        kwargs.pop(k)
    solver = kwargs["solver"]
    if isinstance(solver, diffrax.AbstractRungeKutta) and solver.scan_kind is None:
        # A Runge-Kutta solver's stages default to a checkpointed scan, a
        # custom_vjp, which jvp cannot trace (as diffrax.ForwardMode does).
        kwargs["solver"] = eqx.tree_at(
            lambda s: s.scan_kind, solver, "lax", is_leaf=lambda x: x is None
        )
    return adjoint._loop(
        **kwargs,
        inner_while_loop=ft.partial(_dfx_adjoint._inner_loop, kind="lax"),
        outer_while_loop=ft.partial(_dfx_adjoint._outer_loop, kind="lax"),
    )


def checkpointed_loop(adjoint, *, checkpoints, save_checkpoints, **kwargs):
    """The solve's loop checkpointed for reverse mode, as
    `diffrax.RecursiveCheckpointAdjoint`'s, but with `save_checkpoints`
    checkpoints (not `len(ts)`) for the inner loop that writes a step's
    samples; `checkpoints` for the step loop."""
    for k in ("throw", "passed_solver_state", "passed_controller_state"):
        kwargs.pop(k)

    def inner_while_loop(*args, checkpoints=None, **kw):
        del checkpoints  # diffrax passes len(ts)
        return _dfx_adjoint._inner_loop(
            *args, kind="checkpointed", checkpoints=save_checkpoints, **kw
        )

    outer_while_loop = ft.partial(
        _dfx_adjoint._outer_loop, kind="checkpointed", checkpoints=checkpoints
    )
    return adjoint._loop(
        **kwargs, inner_while_loop=inner_while_loop, outer_while_loop=outer_while_loop
    )


def nondifferentiable_backward(tree, msg: str):
    """Identity that raises `msg` if reverse-mode differentiated."""
    return eqxi.nondifferentiable_backward(tree, msg=msg, symbolic=True)


def unvmap_any(x):
    """True where any element of `x` is true over every batch axis too (an
    unbatched boolean scalar under `jax.vmap`)."""
    return eqxi.unvmap_any(x)


def unvmap_all(x):
    """True where every element of `x` is true over every batch axis too."""
    return eqxi.unvmap_all(x)


def result_code(result):
    """The integer code (a JAX int array) of a `diffrax.RESULTS` item."""
    return result._value


def result_names(enumeration=None) -> dict[int, str]:
    """`{code: name}` of every item of `enumeration` (default `diffrax.RESULTS`)."""
    enumeration = diffrax.RESULTS if enumeration is None else enumeration
    return {int(item._value): name for name, item in enumeration._name_to_item.items()}
