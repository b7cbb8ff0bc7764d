"""Step ends that move with contact events: the tangent controller.

On a frozen grid a change of a parameter slides each onset through the
stages of the step that opens the contact, and the derivative was wrong by
10 % (1 granule, 5 kN, 0.1 s). `TangentController` wraps the contact-aware
controller: step ends inside an event step carry the tangent of the
predicted event time (`_event_in_step`), and entry and exit steps are kept
to 1e-4 of the Hertz time: then 1e-4 against central differences.
"""

from __future__ import annotations

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import jax.tree_util as jtu

from ._controller import ContactAwareController, first_root
from ._impulse import _ImpulseModel


class TangentController(diffrax.AbstractAdaptiveStepSizeController):
    """The contact-aware controller, with step ends that move with contact events.

    It wraps a `ContactAwareController` (as diffrax's
    `ClipStepSizeController` wraps another), which chooses every step; this
    one only moves the step ends' tangents and caps the learned entry and
    exit fractions at `kappa_max`.

    The contact-aware controller passes every step size through `stop_gradient`, so
    AD differentiates the numerical solution on a frozen step grid. Across
    an impact that is a poor derivative: a change of a parameter mostly
    shifts the impact in time, the tangent inside the contact is then about
    `z'' dt_on / dp` (10^2 - 10^3 times the final sensitivity), and the
    frozen grid sees the onset slide through the stages of the step that
    opens the contact, where the contact law is only Hölder continuous. The
    result: derivatives wrong by 1e-3 - 1e-2 (measured), not improved by a
    tighter tolerance.

    Here the value of every step end is unchanged, but the end of a step that
    contains a predicted onset or exit (quadratic prediction from the step's
    start, see `_event_in_step`) carries the tangent of that event time, and
    every other step end carries the tangent of the step's start: inside a
    contact the grid moves rigidly with the event that opened it, so each
    stage keeps its place relative to the onset. Free flight is exact on any
    grid, so there (`onset_ahead`: every gap open at the step's start) the
    step end carries the tangent of the earliest predicted onset however far
    ahead: the entry step, which starts just short of its onset, then moves
    with it. Without that it started with the tangent of the last exit: one
    2D granule, mu = 0, d r_pid / d d0 3.9e-4 off central differences, 3.5e-7
    with it (docs/gradients.md). While some contact is closed, an event
    (onset or exit) predicted within `EVENT_REACH` step lengths does the
    same, so that the step that meets it starts on a grid moving with it
    (the stack against the ceiling: d r_pid / d d0 6.5e-4 -> 8.6e-5 off; the
    gain is the exits': with onsets only, 6.5e-4). During the shock pulse
    the grid is frozen (its end is a fixed step boundary and the pulse is
    fixed in time).
    """

    controller: ContactAwareController
    kappa_max: float = 1e-4
    # False: step ends carry the last event's tangent, not the one ahead (for A/B
    # checks: it leaves d r_ps / d d0 of one 2D granule 1.6e-4 off).
    onset_ahead: bool = eqx.field(static=True, default=True)

    @property
    def rtol(self):
        return self.controller.rtol

    @property
    def atol(self):
        return self.controller.atol

    @property
    def norm(self):
        return self.controller.norm

    def wrap(self, direction):
        return self

    def init(self, terms, t0, t1, y0, dt0, args, func, error_order):
        return self.controller.init(terms, t0, t1, y0, dt0, args, func, error_order)

    def adapt_step_size(
        self, t0, t1, y0, y1_candidate, args, y_error, error_order, controller_state
    ):
        inner = self.controller
        keep, tn, t_next, jump, state, result = inner.adapt_step_size(
            t0, t1, y0, y1_candidate, args, y_error, error_order, controller_state
        )
        yn = jtu.tree_map(lambda a, b: jnp.where(keep, a, b), y1_candidate, y0)
        s_k, any_in = _event_in_step(
            args,
            tn,
            yn,
            jax.lax.stop_gradient(t_next - tn),
            inner.overlap_floor,
            inner.speed_floor,
            self.onset_ahead,
        )
        t_next = t_next + jnp.where(any_in, s_k - jax.lax.stop_gradient(s_k), 0.0)
        t_next = jnp.where(tn < inner.t_pulse, jax.lax.stop_gradient(t_next), t_next)
        state = state._replace(
            kappa_in=jnp.minimum(state.kappa_in, self.kappa_max),
            kappa_out=jnp.minimum(state.kappa_out, self.kappa_max),
        )
        return keep, tn, t_next, jump, state, result


# How many step lengths ahead an event's tangent reaches the step ends while
# some contact is closed (`TangentController.onset_ahead`). The stack against
# the ceiling (dv = 1 mm, 0.02 s), d r_pid / d d0 against central
# differences (spread 6.3e-5): 6.5e-4 with 1 (the step's own length), 4.1e-4
# with 2, -8.6e-5 with 4, 8 and 16 alike, NaN with no bound (ad hoc). One
# 2D granule: its largest error 1.4e-5 with 1, 5.1e-5 with 4 (d r_ps
# / d d0, where the differences' own spread is 2.6e-5).
EVENT_REACH = 4.0


def _event_in_step(model, t, y, h, overlap_floor, speed_floor, onset_ahead=False):
    """Time from t to the earliest contact onset or exit within the next h [s].

    Each gap `g` follows `g + r s + a s^2 / 2` from its rate `r` and its
    acceleration `a` (the gap rate differentiated along the vector field);
    the smallest positive root is the predicted event. Resting touches (gap
    and rate below the floors) are not events. With `onset_ahead`, where
    every gap is open at t the earliest predicted onset counts however far
    beyond h it lies, and otherwise an event within `EVENT_REACH` h.
    Returns (s, found).
    """
    # The gaps' second derivative from the physical state and the physical
    # vector field: the same function of the state as along the transformed
    # one (the same ODE solution), without the impulse model's friction solve
    # (3 granules, 0.3 s: the same steps and r_pid as along the transformed one).
    if isinstance(model, _ImpulseModel):
        y, model = jax.flatten_util.ravel_pytree(model._kinematic(y))[0], model.flat
    f = model.vector_field(t, y)
    (g, r), (_, a) = jax.jvp(model.contact_gaps, (y,), (f,))
    # `first_root` of |g|: the gap itself while open, the overlap while closed.
    sg = jnp.where(g > 0, 1.0, -1.0)
    resting = (jnp.abs(g) < overlap_floor) & (jnp.abs(r) < speed_floor)
    s = jnp.where(resting, jnp.inf, first_root(sg * g, sg * r, sg * a))
    valid = jnp.isfinite(s)
    reach = h
    if onset_ahead:
        # Free flight (every gap open) is exact on any grid: any onset ahead.
        # Otherwise events within EVENT_REACH steps, not beyond: a far
        # prediction near grazing has an unbounded tangent (NaN derivatives
        # with no bound, measured on the stack against the ceiling).
        all_open = jnp.all(g > overlap_floor)
        reach = jnp.where(all_open, jnp.inf, EVENT_REACH * h)
    inside = valid & (jax.lax.stop_gradient(s) < reach)
    s = jnp.where(inside, s, jnp.inf)
    k = jnp.argmin(jax.lax.stop_gradient(s))
    found = jnp.any(inside)
    return jnp.where(found, s[k], 0.0), found
