"""Result codes: diffrax's `RESULTS` extended with pidjax's own.

A run's `SolverStats.result` is a `diffrax.RESULTS` item; a lane of a batch
(`run_lanes`, `sweep`) can also fail before its solve means anything, for
an invalid input. `RESULTS` is diffrax's enumeration extended with that
item (an equinox enumeration subclass, as optimistix and diffrax extend
theirs), so a lane's result is one enumeration.

Stored codes. Batches return, and sweep datasets and JSON store, a result
as an integer (`stored_code`): diffrax's items keep their own integer codes,
and pidjax's own items are numbered from `OWN_CODE_BASE` (100) in the order
they are declared, so that a diffrax release that adds codes never changes
the meaning of a stored integer. `INVALID_INPUT` (100) is the stored code of
`RESULTS.invalid_input`; `result_name` and `result_message` map codes and
items to names and messages.
"""

from __future__ import annotations

import diffrax
import jax.numpy as jnp

from . import _diffrax_compat


class RESULTS(diffrax.RESULTS):  # pyright: ignore
    invalid_input = (
        "An input of the run is invalid (a scene constant, F0 or a run setting "
        "non-finite or out of range, or a granule overlapping a wall or another "
        "at t = 0): the lane was not solved."
    )


# First stored code of pidjax's own items (after diffrax's 0-8 in diffrax 0.6
# and 0.7, with room for diffrax to add codes).
OWN_CODE_BASE = 100
_N_DIFFRAX = len(diffrax.RESULTS)


def _own_index(name: str) -> int:
    return int(_diffrax_compat.result_code(getattr(RESULTS, name))) - _N_DIFFRAX


def as_results(result):
    """`result` (a `diffrax.RESULTS` or `RESULTS` item) as a `RESULTS` item."""
    if isinstance(result, RESULTS):
        return result
    return RESULTS.promote(result)


def stored_code(result):
    """The integer code (a JAX int array, may be traced) of a `RESULTS` or
    `diffrax.RESULTS` item: diffrax's own code for its items, `OWN_CODE_BASE`
    onwards for pidjax's."""
    index = _diffrax_compat.result_code(as_results(result))
    return jnp.where(index >= _N_DIFFRAX, index - _N_DIFFRAX + OWN_CODE_BASE, index)


def code_names() -> dict[int, str]:
    """`{stored code: name}` of every `RESULTS` item."""
    names = {}
    for code, name in _diffrax_compat.result_names(RESULTS).items():
        names[code if code < _N_DIFFRAX else code - _N_DIFFRAX + OWN_CODE_BASE] = name
    return names


def result_name(result) -> str:
    """The name of a result code, e.g. "successful", "max_steps_reached".

    `result` is a `diffrax.RESULTS` or `pidjax.RESULTS` item
    (`sol.stats.result`) or a stored integer code (a lane's `result` from
    `run_lanes` / `sweep`; `INVALID_INPUT` is "invalid_input").
    """
    if isinstance(result, type(diffrax.RESULTS.successful)):
        result = stored_code(result)
    code = int(result)
    return code_names().get(code, f"unknown({code})")


def result_message(result) -> str:
    """The enumeration's message of a result (an item or a stored integer
    code, as `result_name`): "" for "successful", a sentence for a failure."""
    name = result_name(result)
    item = getattr(RESULTS, name, None)
    return "" if item is None else RESULTS[item]


# The stored code of a lane whose traced inputs are invalid (`run_lanes`).
INVALID_INPUT = OWN_CODE_BASE + _own_index("invalid_input")
