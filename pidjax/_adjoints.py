"""The adjoints of the differentiable solves: how AD runs through `diffeqsolve`.

`adjoint="forward"` (jax.jvp / jacfwd; suits 1-2 parameters, memory of one
forward solve per tangent) uses `ForwardAdjoint`, a plain while loop.
`adjoint="reverse"` (jax.grad / jacrev) uses `CheckpointAdjoint(checkpoints)`,
diffrax's `RecursiveCheckpointAdjoint` with few checkpoints for the loop that
writes a step's samples, by default with one checkpoint per step attempt
(and a step budget of at most `MAX_CHECKPOINTS` = 2^17 attempts): with
fewer, the backward pass recomputes runs of steps in its own compiled loop,
and the step grid (rounded to 24 bits by the controller, so that last-bit
round-off rarely moves it) must come out the same as the forward pass's.
The checkpoints take ~280 B each for 1 granule, ~610 B for 3 (measured). With
`CheckpointAdjoint(checkpoints=k)` below the attempts, the recomputed steps'
round-off can still move a step now and then: measured 6e-6 .. 3.3e-4 off
forward mode in d r_ps / d d0 (1 granule, 0.05 s, 4 checkpoints), against
<= 7e-6 with one per attempt (tests/test_gradients.py).
Reverse and forward mode agree to the grid's noise (<= 7e-6; 3.4e-3 before
the impulse formulation and the moving step ends, docs/gradients.md).
Forward mode is the cheaper for 1-2 parameters; at 3 the two are about even
(docs/gradients.md, over the values-only differentiable solve: 1 granule
over 10 s, forward mode 1.8x for 1 parameter, 3.2x for 3, reverse mode 3.9x
for one measure; 3 granules over 0.3 s 2.0x, 4.4x and 3.9x; that primal
costs 1.7x and 5.6x the fast `simulate`).
"""

from __future__ import annotations

import diffrax
import equinox as eqx

from . import _diffrax_compat


class ForwardAdjoint(diffrax.AbstractAdjoint):
    """Forward-mode (jax.jvp) differentiation of `diffeqsolve`: a plain while loop.

    diffrax's `RecursiveCheckpointAdjoint` is a `custom_vjp` (no jvp) and
    `DirectAdjoint` nests bounded loops of depth log16(max_steps). This one
    runs the solve in a `lax.while_loop` (`diffrax.ForwardMode` where diffrax
    has it, >= 0.7), which jvp differentiates at the cost of carrying the
    tangents; reverse mode raises an error that names the alternative.
    """

    def loop(self, **kwargs):
        final_state = _diffrax_compat.forward_mode_loop(self, **kwargs)
        return _diffrax_compat.nondifferentiable_backward(
            final_state, msg="ForwardAdjoint supports forward mode only: use mode='reverse'"
        )


# Checkpoints of the inner loop that writes a step's samples, in reverse mode
# (`CheckpointAdjoint`).
SAVE_CHECKPOINTS = 8


class CheckpointAdjoint(diffrax.RecursiveCheckpointAdjoint):
    """`diffrax.RecursiveCheckpointAdjoint` with a small checkpoint buffer for
    the inner loop that writes each step's samples (`SaveAt(ts=...)`).

    diffrax 0.6.0 gives that inner loop `len(ts)` checkpoints, so the backward
    pass of *every* step sets up a buffer as long as the whole output (20 001
    samples for 10 s at 2 kHz), although a step writes about one sample. Here
    it gets `save_checkpoints` (default `SAVE_CHECKPOINTS` = 8): a step that
    writes more recomputes its interpolations from them (the same values: the
    inner loop holds no step control; tests/test_adjoint.py checks the
    derivative against forward mode's where steps write ~11 samples each
    against 2 checkpoints: 7e-13). Measured (1
    granule, 10 s, tol 1e-9, `jax.value_and_grad` of r_pid + 1e-3
    bandwidth_ps in d0, 25 000 outer checkpoints, over the values-only
    solve, medians of 5; two ad-hoc runs): `len(ts)` 7.8x and
    7.8x; 1: 8.3x; 2: 5.4x; 4: 4.2x and 4.4x; 8: 4.2x; 16: 4.7x; 64: 6.4x.
    On 0.05 s the derivative agrees with diffrax's to 5e-14; on the 3-granule
    stack over 0.3 s (601 samples) the time is the same (3.6x).

    Args:
        checkpoints: step checkpoints, as `diffrax.RecursiveCheckpointAdjoint`.
        save_checkpoints: checkpoints of the inner sample-writing loop (>= 1).
    """

    save_checkpoints: int = eqx.field(static=True, default=SAVE_CHECKPOINTS)

    def __check_init__(self):
        if not (isinstance(self.save_checkpoints, int) and self.save_checkpoints >= 1):
            raise ValueError(
                f"save_checkpoints must be an int >= 1, got {self.save_checkpoints!r}"
            )

    def loop(self, **kwargs):
        if self.checkpoints is None and kwargs.get("max_steps") is None:
            # diffrax's own adjoint makes such a solve non-differentiable.
            raise ValueError(
                "CheckpointAdjoint: pass checkpoints= or a finite max_steps, so that "
                "the forward pass's checkpoint buffer can be sized"
            )
        return _diffrax_compat.checkpointed_loop(
            self,
            checkpoints=self.checkpoints,
            save_checkpoints=self.save_checkpoints,
            **kwargs,
        )


MODES = ("forward", "reverse")
# Reverse mode's default step budget, one checkpoint per attempt: covers 1
# granule over 10 s (~20 000 attempts) and the 3-granule stack over 2 s
# (~20 000 - 50 000); the buffers take ~37 MiB in 1D and ~80 MiB in 2D
# (docs/gradients.md). Longer runs need `checkpoints=` below `max_steps`: the
# backward pass then recomputes between checkpoints, which the controller's
# 24-bit step sizes mostly keep on the forward grid (4 checkpoints: 6e-6 ..
# 3.3e-4, measured).
MAX_CHECKPOINTS = 2**17


def adjoint_for(mode: str, checkpoints=None):
    """The adjoint of an AD mode: "forward" -> `ForwardAdjoint()`, "reverse" ->
    `CheckpointAdjoint(checkpoints)`; ValueError naming `mode` otherwise."""
    if mode == "forward":
        return ForwardAdjoint()
    if mode == "reverse":
        return CheckpointAdjoint(checkpoints=checkpoints)
    raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
