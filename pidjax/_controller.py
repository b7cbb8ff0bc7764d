"""Contact-aware adaptive step control: long steps in free flight, no missed impacts.

A PI controller on a nondimensional error norm, plus three event rules that
follow from the problem's measured failure modes:

1. *The shock pulse is a step boundary.* No step crosses t0, so an adaptive
   solver can never step over the whole pulse and return z = 0.
2. *Land on contact onsets.* From the state at the start of a step, every
   contact that is not yet closed has a gap g, a closing speed w = -g' and a
   bound a on |g''| (`gap_acceleration_bound`). The gap cannot close before
   the positive root of `g - w s - a s^2 / 2 = 0`; the step is clipped to that
   time plus a small *entry step*, a fraction `entry_fraction` of the Hertz
   contact time at the closing speed. So a free-flight step ends at most a
   sliver into the next contact, instead of being rejected into it 11-27 times,
   and no contact can be stepped over.
3. *Never accept a step deep into a new contact.* If a step opened a contact
   (gap > 0 at its start, <= 0 at its end) further than two entry steps past
   the linearly interpolated onset, it is rejected and retried to end one entry
   step past the onset, whatever the error estimate said (high-order stages
   can all miss a contact that only the last one sees).

The error norm is the maximum over channels of |error| / scale / tol, with the
scales of `Model*.error_scales`: positions against the largest Hertz overlap,
velocities against the post-shock PS velocity, energies against the input
energy scale. The controller also counts impacts (accepted contact onsets) and
records the largest overlap and closing speed, for the Solution's statistics.
"""

from __future__ import annotations

import diffrax
import jax
import jax.numpy as jnp
import jax.tree_util as jtu

from ._contact import hertz_contact_time


def _max_scaled(err, scales):
    leaves = jtu.tree_leaves(jtu.tree_map(lambda e, s: jnp.abs(e) / s, err, scales))
    leaves = [jnp.max(x) for x in leaves if x.size]
    return jnp.max(jnp.stack(leaves))


class ContactAwareController(diffrax.AbstractAdaptiveStepSizeController):
    """PI step control with the event rules of this module's docstring.

    Attributes:
        tol: tolerance on the nondimensional error norm [-].
        scales: state-shaped absolute scales (SI) of the error norm.
        t_pulse: end of the shock pulse, a forced step boundary [s].
        m_eff, R_eff, E_eff: constants of every candidate contact, for the
            Hertz contact time [kg], [m], [Pa].
        speed_floor: smallest closing speed used for the contact time [m/s].
        entry_fraction: entry step as a fraction of the contact time [-].
        dtmin: smallest step [s]; a run that needs less fails with a result code.
    """

    tol: jax.Array
    scales: object
    t_pulse: jax.Array
    m_eff: jax.Array
    R_eff: jax.Array
    E_eff: jax.Array
    speed_floor: jax.Array
    entry_fraction: jax.Array
    dtmin: jax.Array
    safety: float = 0.9
    factormin: float = 0.2
    factormax: float = 10.0
    pcoeff: float = 0.4
    icoeff: float = 0.3
    norm: object = None  # required by the abstract base; the norm is `_max_scaled`

    @property
    def rtol(self):
        return self.tol

    @property
    def atol(self):
        return self.tol

    def wrap(self, direction):
        return self

    def _entry(self, speed):
        speed = jnp.maximum(speed, self.speed_floor)
        return self.entry_fraction * hertz_contact_time(
            self.m_eff, self.R_eff, self.E_eff, speed
        )

    def init(self, terms, t0, t1, y0, dt0, args, func, error_order):
        if dt0 is None:
            dt0 = jnp.min(self._entry(jnp.zeros_like(self.m_eff)), initial=self.t_pulse)
        dt0 = jnp.minimum(dt0, jnp.maximum(self.t_pulse - t0, self.dtmin))
        zero = jnp.zeros((), dtype=jnp.result_type(t0))
        state = (jnp.ones_like(zero), jnp.zeros((), dtype=int), zero, zero)
        return t0 + dt0, state

    def adapt_step_size(
        self, t0, t1, y0, y1_candidate, args, y_error, error_order, controller_state
    ):
        model = args
        prev_inv, impacts, max_overlap, max_speed = controller_state
        h = t1 - t0
        y1 = y1_candidate

        # PI control on the nondimensional error.
        err = _max_scaled(y_error, self.scales) / self.tol
        finite = jnp.isfinite(err)
        keep_err = finite & (err <= 1.0)
        inv = jnp.where(finite, 1.0 / jnp.maximum(err, 1e-10), 0.0)
        order = 5.0
        factor = self.safety * inv ** ((self.pcoeff + self.icoeff) / order)
        factor = factor * prev_inv ** (-self.pcoeff / order)
        factor = jnp.clip(
            factor,
            jnp.where(keep_err, 1.0, self.factormin),
            jnp.where(keep_err, self.factormax, self.safety),
        )
        factor = jax.lax.stop_gradient(factor)
        dt = h * factor

        # Rule 3: reject a step that went deep into a new contact.
        g0, r0 = model.contact_gaps(y0)
        g1, r1 = model.contact_gaps(y1)
        onset = (g0 > 0) & (g1 <= 0)
        frac = jnp.where(onset, g0 / jnp.where(onset, g0 - g1, 1.0), 1.0)
        t_on = t0 + h * frac
        closing = jnp.maximum(-r0, (g0 - g1) / h)
        entry_on = self._entry(closing)
        too_deep = onset & (t1 - t_on > 2.0 * entry_on)
        deep = jnp.any(too_deep)
        keep = keep_err & ~deep
        dt_event = jnp.min(
            jnp.where(too_deep, t_on + entry_on - t0, jnp.inf), initial=jnp.inf
        )
        dt = jnp.where(deep, jnp.minimum(dt, dt_event), dt)

        # Rule 2: from where we go on, clip to the earliest possible onset.
        tn = jnp.where(keep, t1, t0)
        gn = jnp.where(keep, g1, g0)
        wn = -jnp.where(keep, r1, r0)
        a = model.gap_acceleration_bound(y0, y1, h)
        root = wn + jnp.sqrt(jnp.maximum(wn**2 + 2.0 * a * jnp.maximum(gn, 0.0), 0.0))
        s_star = jnp.where(root > 0, 2.0 * gn / jnp.where(root > 0, root, 1.0), jnp.inf)
        s_clip = jnp.where(gn > 0, s_star + self._entry(wn), jnp.inf)
        dt = jnp.minimum(dt, jnp.min(s_clip, initial=jnp.inf))

        # Rule 1: the end of the pulse is a step boundary.
        dt = jnp.where(tn < self.t_pulse, jnp.minimum(dt, self.t_pulse - tn), dt)
        dt = jax.lax.stop_gradient(dt)
        result = diffrax.RESULTS.where(
            dt < self.dtmin, diffrax.RESULTS.dt_min_reached, diffrax.RESULTS.successful
        )
        dt = jnp.maximum(dt, self.dtmin)

        # Statistics of accepted steps.
        overlap = jnp.max(-g1, initial=0.0)
        impacts = impacts + jnp.where(keep, jnp.sum(onset), 0)
        max_overlap = jnp.where(keep, jnp.maximum(max_overlap, overlap), max_overlap)
        speed = jnp.max(jnp.where(onset, closing, 0.0), initial=0.0)
        max_speed = jnp.where(keep, jnp.maximum(max_speed, speed), max_speed)
        prev_inv = jnp.where(keep, jnp.where(inv > 0, inv, 1.0), prev_inv)
        state = (prev_inv, impacts, max_overlap, max_speed)
        return keep, tn, tn + dt, False, state, result
