"""Contact-aware adaptive step control: long steps in free flight, no missed impacts.

A PI controller on a nondimensional error norm, plus event rules that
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
   can all miss a contact that only the last one sees); if the retry would
   be mostly free flight, it lands at the onset first.
4. *Land on the friction kink* (2D, with `kink_coeff`): where the normal
   force of a separating contact changes sign, `mu |N|` has a kink; the
   step lands on its predicted time as on an onset.

With an exact free flight (`exact_free_flight`, the Lawson solvers) a step
after a zero-error one, or from a state with every contact open, goes
straight to the earliest possible onset (rule 2) instead of growing by the
PI factor.

The error norm is the maximum over channels of |error| / scale / tol, with the
scales of `Model*.error_scales`: positions against the largest Hertz overlap,
velocities against the post-shock PS velocity or the scene's own largest
initial speed, energies against the input energy scale plus the initial
kinetic energy. The controller also counts impacts (accepted contact onsets) and
records the largest overlap and closing speed, for the Solution's statistics.
A contact already closed at t = 0 (gap <= 0: a zero-clearance start) counts as
an impact at t = 0, with its closing speed, if it is closing then (the gap
shrinking); a resting touch (closing speed 0, e.g. a stack at rest, or a
granule against a wall of the PS at rest) is not an impact, and neither is
the later loading of such a touch that never opens (a wall that pushes a
touching granule), whose largest overlap is still recorded.
"""

from __future__ import annotations

from typing import NamedTuple

import diffrax
import jax
import jax.numpy as jnp
import jax.tree_util as jtu

from . import _fastmath
from ._contact import HERTZ_TIME, hertz_contact_time
from ._lanes import lane_cond


def _max_scaled(err, scales):
    leaves = jtu.tree_leaves(jtu.tree_map(lambda e, s: jnp.abs(e) / s, err, scales))
    leaves = [jnp.max(x) for x in leaves if x.size]
    return jnp.max(jnp.stack(leaves))


class ControllerState(NamedTuple):
    """State of `ContactAwareController` between step attempts.

    Attributes:
        prev_inv: `1 / err` of the last accepted step, the PI memory [-].
        kappa_in: learned entry step, a fraction of the Hertz time [-].
        kappa_out: learned exit step, a fraction of the Hertz time [-].
        impacts: accepted contact onsets so far.
        max_overlap: largest overlap at an accepted step end [m].
        max_speed: largest closing speed at an accepted onset [m/s].
    """

    prev_inv: jax.Array
    kappa_in: jax.Array
    kappa_out: jax.Array
    impacts: jax.Array
    max_overlap: jax.Array
    max_speed: jax.Array


class _Crossings(NamedTuple):
    """Contacts that opened or closed during a step attempt (`_crossings`)."""

    g0: jax.Array  # gaps at the step's start [m]
    r0: jax.Array  # their rates [m/s]
    g1: jax.Array  # gaps at the candidate end [m]
    r1: jax.Array
    onset: jax.Array  # open at the start, closed at the end
    leave: jax.Array  # closed at the start, open at the end
    cross: jax.Array  # either
    t_x: jax.Array  # linearly interpolated time of the crossing [s]
    closing: jax.Array  # closing speed of an onset [m/s]
    tc_x: jax.Array  # Hertz time at the crossing's speed [s]


def first_root(x, rate, accel):
    """Earliest `s > 0` at which `x + rate s + accel s^2 / 2` reaches zero,
    for `x >= 0` [s]; inf where it never does.

    Every event time of the step control is this root: the earliest possible
    onset of an open gap `g` closing at `w` with `|g''| <= a` is
    `first_root(g, -w, -a)` (rule 2), and the predicted exit of a closed
    contact (`g <= 0`) opening at `r > 0` with `g'' = a` is
    `first_root(-g, -r, -a)`. Written as `2 x / (sqrt(D) - rate)`, `D =
    rate^2 - 2 accel x`: the root without cancellation, finite where
    `accel` vanishes. `pidjax._tangent._event_in_step` predicts events with
    the same root.
    """
    disc = rate**2 - 2.0 * accel * x
    root = -rate + jnp.sqrt(jnp.where(disc > 0, disc, 0.0))
    valid = (disc > 0) & (root > 0)
    return jnp.where(valid, 2.0 * x / jnp.where(valid, root, 1.0), jnp.inf)


class ContactAwareController(diffrax.AbstractAdaptiveStepSizeController):
    """PI step control with the event rules of this module's docstring.

    Each rule is a method below, with its reason; `adapt_step_size` applies
    them in turn. The state between attempts is a `ControllerState`.

    Attributes (set per scene by `pidjax._stepping._make_controller`):
        tol: tolerance on the nondimensional error norm [-].
        scales: state-shaped absolute scales (SI) of the error norm.
        t_pulse: end of the shock pulse, a forced step boundary [s].
        m_eff, R_eff, E_eff: constants of every candidate contact, for the
            Hertz contact time [kg], [m], [Pa].
        speed_floor: smallest closing speed used for the contact time [m/s].
        overlap_floor: overlaps and gaps below this, that stay below it over
            the proposed step, are resting touches, left to the error control [m].
        entry_fraction: entry step as a fraction of the contact time [-]
            (the first one; later ones are learned, `_learn_fractions`).
        dtmin: smallest step [s]; a run that needs less fails with a result code.

    Attributes (choices, with defaults):
        kink_coeff: `c` of every candidate contact [m^(1/4) s], where the
            normal force changes sign at `delta^(5/4) = c |delta'|` (rule 4);
            None: no rule 4.
        reject_order: order q of the error law `err ~ h^q` by which a
            rejected step shrinks; None: the PI factor.
        exact_free_flight: the solver's free flight is exact (Lawson): after
            a step with zero error, or where every contact is open, the next
            step may grow to what the event rules allow.

    Attributes (tunable numbers, with defaults):
        marches: free-flight march steps towards the earliest onset (>= 1), 2.
        kink_fraction: crossing step over the friction kink, a fraction of
            the contact time [-], 1e-4 (rule 4).
        land_first, land_short: a rejected entry whose retry would fly free
            for more than `land_first` (0.1) of its in-contact part is
            retried to `land_short` (0.999) of the way to the onset (rule 3).
        exit_fraction: approach to a predicted exit, at most this fraction
            of the time left per step [-], 0.6.
        contact_fraction: longest step inside a closing contact, a fraction
            of the contact time [-], 0.1.
        safety, factormin, factormax, pcoeff, icoeff: the PI controller's,
            as diffrax's `PIDController`: 0.9, 0.2, 10, 0.4, 0.3.
        pi_order: the order in the PI exponents [-], 5 for every solver.
        free_factormax: growth after a zero-error step with exact free
            flight [-], 1e6.
        err_floor: smallest error norm the PI factor divides by [-], 1e-10.
        sane_err: above this error norm [-] (1e4) a candidate says nothing
            about event times or accelerations.
        deep_entries: rule 3 rejects a step that ends more than this many
            entry steps past an onset [-], 2.
        learn_gain, learn_exponent, learn_min, learn_max: an entry or exit
            fraction is multiplied by `clip(learn_gain (1/err)^learn_exponent,
            learn_min, learn_max)` after each entry or exit: 0.5, 0.8, 0.1, 2.
        fraction_min, fraction_max: bounds of the learned fractions [-],
            1e-5 and 0.2.
        batched: the controller runs on lanes batched by `jax.vmap`: its
            conditionals skip their costly branch only where no lane needs
            it (`pidjax._lanes.lane_cond`; the same steps lane by lane).
    """

    tol: jax.Array
    scales: object
    t_pulse: jax.Array
    m_eff: jax.Array
    R_eff: jax.Array
    E_eff: jax.Array
    speed_floor: jax.Array
    overlap_floor: jax.Array
    entry_fraction: jax.Array
    dtmin: jax.Array
    kink_coeff: jax.Array | None = None
    reject_order: float | None = None
    exact_free_flight: bool = False
    batched: bool = False
    marches: int = 2
    kink_fraction: float = 1e-4
    land_first: float = 0.1
    land_short: float = 0.999
    exit_fraction: float = 0.6
    contact_fraction: float = 0.1
    safety: float = 0.9
    factormin: float = 0.2
    factormax: float = 10.0
    free_factormax: float = 1e6
    pcoeff: float = 0.4
    icoeff: float = 0.3
    pi_order: float = 5.0
    err_floor: float = 1e-10
    sane_err: float = 1e4
    deep_entries: float = 2.0
    learn_gain: float = 0.5
    learn_exponent: float = 0.8
    learn_min: float = 0.1
    learn_max: float = 2.0
    fraction_min: float = 1e-5
    fraction_max: float = 0.2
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
        kappa = jnp.asarray(self.entry_fraction, zero.dtype)
        # Contacts closed and closing at the start are impacts at t0 (no step
        # can see them open); their initial overlap counts too.
        g, r = args.contact_gaps(y0)
        closing = jnp.where(g <= 0, jnp.maximum(-r, 0.0), 0.0)
        impacts = jnp.sum(closing > 0).astype(int)
        max_speed = jnp.max(closing, initial=0.0).astype(zero.dtype)
        max_overlap = jnp.max(-g, initial=0.0).astype(zero.dtype)
        state = ControllerState(
            jnp.ones_like(zero), kappa, kappa, impacts, max_overlap, max_speed
        )
        return t0 + dt0, state

    def _contact_time(self, speed):
        """Hertz contact time [s] of every candidate at closing speed `speed`
        [m/s] (floored), `speed` of shape (..., candidates).

        `hertz_contact_time` as `HERTZ_TIME (q / v)^(1/5)`, `q = m_eff^2 /
        (R_eff E_eff^2)`, the power as one exp and two logs (`_fastmath`, in
        one vectorised op of its own, `fused_apart`): `**` was half the cost
        of this controller (3 granules: 0.9 of 1.7 us per step attempt).
        """
        q = self.m_eff**2 / (self.R_eff * self.E_eff**2)
        speed = jnp.maximum(speed, self.speed_floor)

        def tc(v):
            return HERTZ_TIME * _fastmath.exp(0.2 * (_fastmath.log(q) - _fastmath.log(v)))

        return _fastmath.fused_apart(tc, speed)

    def adapt_step_size(
        self, t0, t1, y0, y1_candidate, args, y_error, error_order, controller_state
    ):
        """Accept or reject a step attempt and choose the next step: the PI
        factor, then the event rules (see each method), then rule 1."""
        model, state = args, controller_state
        h = t1 - t0
        y1 = y1_candidate
        err, finite, keep_err, inv = self._error(y_error)
        dt = h * self._pi_factor(err, keep_err, inv, state.prev_inv)
        x = self._crossings(model, t0, h, y0, y1)
        keep = keep_err & ~jnp.any(self._too_deep(x, t1, state.kappa_in))
        kappa_in, kappa_out = self._learn_fractions(state, inv, x)
        retry = self._retry_to_event(t0, x, kappa_in, kappa_out)
        sane = finite & (err < self.sane_err)
        dt = jnp.where(keep | ~sane, dt, jnp.minimum(dt, retry))
        tn = jnp.where(keep, t1, t0)

        # From where we go on: the state, its gaps and rates.
        yn = jtu.tree_map(lambda a, b: jnp.where(keep, a, b), y1, y0)
        gn = jnp.where(keep, x.g1, x.g0)
        if self.exact_free_flight:
            dt = self._free_flight_growth(dt, keep, gn, tn, h)
        rn = jnp.where(keep, x.r1, x.r0)
        is_open = gn > 0
        resting = self._resting(gn, rn, dt)
        y_acc = jtu.tree_map(lambda a, b: jnp.where(sane, a, b), y1, y0)
        a = model.gap_acceleration_bound(y0, y_acc, h)
        clip_on = self._onset_clip(model, yn, gn, rn, a, dt, kappa_in, is_open)
        tc_n = self._contact_time(jnp.abs(rn))  # exits and closing contacts
        separating = (~is_open) & (rn > 0) & ~resting
        accel = jnp.maximum((x.r1 - x.r0) / h, 0.0)  # separation accelerates
        clip_off = self._exit_clip(gn, rn, accel, kappa_out, tc_n)
        clip = jnp.minimum(
            jnp.where(is_open & ~resting, clip_on, jnp.inf),
            jnp.where(separating, clip_off, jnp.inf),
        )
        if self.kink_coeff is not None:
            clip = jnp.minimum(clip, self._kink_clip(gn, rn, accel, separating, tc_n))
        closing_in = (~is_open) & (rn < 0) & ~resting
        clip = jnp.minimum(
            clip, jnp.where(closing_in, self._in_contact_clip(tc_n), jnp.inf)
        )
        dt = jnp.minimum(dt, jnp.min(clip, initial=jnp.inf))
        dt = _quantize(dt)
        dt, result = self._pulse_and_floor(dt, tn)
        state = self._statistics(state, keep, x, inv, kappa_in, kappa_out)
        return keep, tn, tn + dt, False, state, result

    def _error(self, y_error):
        """The nondimensional error norm `max |error| / scale / tol`, whether
        it is finite and accepts the step (<= 1), and its inverse (0 where
        not finite; the norm floored at `err_floor`, so a zero error is a
        large but finite inverse)."""
        err = _max_scaled(y_error, self.scales) / self.tol
        finite = jnp.isfinite(err)
        keep_err = finite & (err <= 1.0)
        inv = jnp.where(finite, 1.0 / jnp.maximum(err, self.err_floor), 0.0)
        return err, finite, keep_err, inv

    def _pi_factor(self, err, keep_err, inv, prev_inv):
        """The PI controller's step factor (as diffrax's `PIDController`).

        Order-5 exponents (`pi_order`) for every solver, Dopri8 included:
        with its own order (8) it took 20-40 % more attempts at the same
        tolerance for a 2-4x smaller residual, and the same work at matched
        residual (1 granule 10 s, residual ~1.2e-10: 22 409 attempts at tol
        1e-9 vs 21 786 at 1e-10 with order 5; ad-hoc runs); the delta^(1/4)
        damping term caps the order the steps see in contact anyway.

        With `reject_order`, a rejected step shrinks by the error law of its
        tableau's order (err ~ h^q): in the bulk of a contact Dopri8's error
        grows as h^9, and the order-5 factor cut a rejected step to ~0.6 of
        its size where ~0.75 met the tolerance (traced on lawson8 runs).

        With `exact_free_flight` (the Lawson solvers): a step in free flight
        (after the pulse, no contact closed at any stage) integrates a
        vanishing interaction, so its error estimate is exactly zero and its
        flow exact. Its successor may then grow to whatever the event rules
        allow, not by the PI factor (at most ~14 per step from a zero error:
        from a nanosecond exit step, 7 steps to the next onset; most of the
        free-flight attempts of a 3-granule run).
        """
        pw = _fastmath.power  # `**` is a libm call per use
        order = self.pi_order
        factor = self.safety * pw(inv, (self.pcoeff + self.icoeff) / order)
        factor = factor * pw(prev_inv, -self.pcoeff / order)
        if self.reject_order is not None:
            retry = self.safety * pw(inv, 1.0 / self.reject_order)
            factor = jnp.where(keep_err, factor, retry)
        factor = jnp.clip(
            factor,
            jnp.where(keep_err, 1.0, self.factormin),
            jnp.where(keep_err, self.factormax, self.safety),
        )
        if self.exact_free_flight:
            factor = jnp.where(err == 0, self.free_factormax, factor)
        return factor

    def _crossings(self, model, t0, h, y0, y1):
        """Contacts that opened or closed during the step, at linearly
        interpolated times, and the Hertz time at their speeds.

        The contact times matter only where a contact opened or closed (most
        attempts lie inside a contact or in free flight): the power is
        skipped otherwise.
        """
        g0, r0 = model.contact_gaps(y0)
        g1, r1 = model.contact_gaps(y1)
        onset = (g0 > 0) & (g1 <= 0)
        leave = (g0 <= 0) & (g1 > 0)
        cross = onset | leave
        frac = jnp.where(cross, g0 / jnp.where(cross, g0 - g1, 1.0), 1.0)
        t_x = t0 + h * frac
        rate = jnp.abs(g1 - g0) / h
        closing = jnp.maximum(-r0, rate)
        speed_x = jax.lax.stop_gradient(jnp.where(onset, closing, rate))
        cond = lane_cond if self.batched else jax.lax.cond
        tc_x = cond(jnp.any(cross), lambda v: self._contact_time(v), jnp.ones_like, speed_x)
        return _Crossings(g0, r0, g1, r1, onset, leave, cross, t_x, closing, tc_x)

    def _too_deep(self, x, t1, kappa_in):
        """Rule 3: a step that opened a contact and ended further than
        `deep_entries` entry steps past its onset is rejected, whatever the
        error estimate said (high-order stages can all miss a contact that
        only the last one sees). A touch that round-off opens and closes
        within the resting floor (`_resting_crossing`) is no onset to resolve."""
        deep = t1 - x.t_x > self.deep_entries * kappa_in * x.tc_x
        return x.onset & ~self._resting_crossing(x) & deep

    def _learn_fractions(self, state, inv, x):
        """Entry and exit steps learn their size: after each step that opened
        (closed) a contact, the fraction of the contact time it spent inside
        grows or shrinks with the error it made. The damping term ~
        delta^(1/4) delta' makes the error of a step that spends a time tau
        inside grow like tau^(5/4): hence the exponent 4/5
        (`learn_exponent`)."""
        adjust = jnp.clip(
            self.learn_gain * _fastmath.power(inv, self.learn_exponent),
            self.learn_min,
            self.learn_max,
        )

        def learn(kappa, happened):
            happened = jnp.any(happened)
            learned = jnp.clip(kappa * adjust, self.fraction_min, self.fraction_max)
            return jnp.where(happened, learned, kappa)

        return learn(state.kappa_in, x.onset), learn(state.kappa_out, x.leave)

    def _retry_to_event(self, t0, x, kappa_in, kappa_out):
        """Rule 3's retry: a rejected step that opened or closed a contact is
        retried to end one learned entry (exit) step past that event, instead
        of blindly shrinking [s from t0].

        A retry that would fly free for more than `land_first` of its step
        inside lands at the onset first (`land_short` of the way): a step
        whose stages mostly miss a fresh contact can underestimate its error
        (measured: err 0.13 accepted, for a residual jump of 3e-9, at a first
        entry after a long free flight; the same step started at the onset:
        7.5).
        """
        kappa_x = jnp.where(x.onset, kappa_in, kappa_out)
        x_step = kappa_x * x.tc_x
        free_part = x.t_x - t0
        lands = x.onset & (free_part > self.land_first * x_step)
        target = jnp.where(lands, t0 + self.land_short * free_part, x.t_x + x_step)
        return jnp.min(jnp.where(x.cross, target - t0, jnp.inf), initial=jnp.inf)

    def _free_flight_growth(self, dt, keep, gn, tn, h):
        """With exact free flight: every contact open where we go on (after
        the pulse; touches below the resting floor excluded) makes the next
        step free flight up to the next onset, which rule 2 finds, as after a
        step with zero error. So the first step after an exit is not the exit
        step's size again."""
        free_next = keep & jnp.all(gn > self.overlap_floor) & (tn >= self.t_pulse)
        return jnp.where(free_next, jnp.maximum(dt, self.free_factormax * h), dt)

    def _resting_crossing(self, x):
        """Crossings between two gaps both within `overlap_floor` of zero: a
        resting touch opened or closed by round-off (granules placed
        touching, whose gaps come out at +-1e-17 m, push each other apart at
        1e-15 m/s). Resolved as impacts, they cost a 10 s run of 8 touching
        granules at rest 152 447 steps, nearly all rejected (168 without)."""
        floor = self.overlap_floor
        return (jnp.abs(x.g0) < floor) & (jnp.abs(x.g1) < floor)

    def _resting(self, gn, rn, dt):
        """Resting touches: overlap or gap below `overlap_floor` that would
        stay below it over the proposed step (a stack at rest). They carry no
        force worth resolving; the event rules leave them to the error
        control."""
        return (jnp.abs(gn) < self.overlap_floor) & (jnp.abs(rn) * dt < self.overlap_floor)

    def _onset_clip(self, model, yn, gn, rn, a, dt, kappa_in, is_open):
        """Rule 2: the longest step [s] towards the earliest possible onset
        of each open contact.

        March along the exact free flight to the earliest possible onset
        (each march step is the `first_root` of the gap's quadratic bound,
        so it cannot pass an onset), then allow the learned entry step. A
        step that ends inside a contact carries the damping force's jump
        (~ delta^(1/4)) in its last stages, and its error grows with its
        whole length: so land just short of a distant onset first, and only
        enter with the learned entry step once the onset is within one. A
        grazing contact can be much shorter than the Hertz time: its length
        is set by the wall turning round, at least 2 w / a; the entry step
        stays below half of that, so no contact fits inside one step.

        If the proposed step ends before the earliest possible onset of every
        open contact (as inside a contact, where steps are microseconds and
        the other gaps millimetres; so 98 % of the attempts of a 3-granule
        run, 0.5 s at tol 1e-10), the march would end at dt and bind nothing:
        it is skipped. The step is the same (checked on every attempt of 1, 3
        and 5 granule runs); only the last bit of the power in
        `_contact_time` can differ when compiled inside the conditional. The
        step size alone depends on the march, and carries no tangent.
        """

        def onsets(g, w):
            return jnp.where(is_open, first_root(jnp.maximum(g, 0.0), -w, -a), jnp.inf)

        step0 = onsets(gn, -rn)

        def march(operands):
            yn, step0, a, dt, kappa_in = operands
            s = jnp.minimum(jnp.min(step0, initial=jnp.inf), dt)
            for _ in range(self.marches - 1):
                g, r = model.contact_gaps(model.free_flow(yn, s))
                s = jnp.minimum(s + jnp.min(onsets(g, -r), initial=jnp.inf), dt)
            g, r = model.contact_gaps(model.free_flow(yn, s))
            w = -r
            t_onset = s + onsets(g, w)
            grazing = w / jnp.where(a > 0, a, 1.0)
            entry = kappa_in * self._contact_time(w)  # at the march's end speed
            entry = jnp.where(a > 0, jnp.minimum(entry, jnp.maximum(grazing, 0.0)), entry)
            return jnp.where(t_onset <= entry, t_onset + entry, t_onset)

        no_onset = dt <= jnp.min(step0, initial=jnp.inf)
        operands = jax.lax.stop_gradient((yn, step0, a, dt, kappa_in))
        if self.batched:
            return lane_cond(
                ~no_onset, march, lambda _: jnp.full_like(gn, jnp.inf), operands
            )
        return jax.lax.cond(no_onset, lambda _: jnp.full_like(gn, jnp.inf), march, operands)

    def _exit_clip(self, gn, rn, accel, kappa_out, tc_n):
        """Exits [s]: the same delta^(1/4) singularity as onsets. Approach the
        predicted exit geometrically (each step at most `exit_fraction` of
        the time left), and cross only once the time left is below the
        learned exit step."""
        tau = first_root(-gn, -rn, -accel)
        cross_ok = tau <= kappa_out * tc_n
        return jnp.where(cross_ok, tau + kappa_out * tc_n, self.exit_fraction * tau)

    def _kink_clip(self, gn, rn, accel, separating, tc_n):
        """Rule 4 [s]: near the end of a restitution the damping pulls (N <
        0), so the friction `mu |N| tanh(k_s s)` has a kink where N changes
        sign: `A delta^(3/2) = gamma |delta'|`, i.e. at the overlap `delta_k
        = (c |delta'|)^(4/5)`. Steps across it were rejected 3 times in 4
        (lawson8, 3 granules), and the controller crept up to it in pairs of
        attempts. So land on it as on an onset: just short of it while it is
        further than a small crossing step (`kink_fraction` of the contact
        time), then across it by that step. delta' hardly changes there (N =
        0 means no acceleration), so the prediction is good."""
        d_k = _fastmath.power(jnp.maximum(self.kink_coeff * rn, _TINY), 0.8)
        g_s = gn + d_k  # < 0 while N > 0
        pre = separating & (self.kink_coeff > 0) & (g_s < 0)
        tau_s = first_root(-g_s, -rn, -accel)
        eps = self.kink_fraction * tc_n
        clip_k = jnp.where(tau_s <= eps, tau_s + eps, tau_s)
        return jnp.where(pre, clip_k, jnp.inf)

    def _in_contact_clip(self, tc_n):
        """Inside a contact that is still closing, no step may span more than
        `contact_fraction` of the contact time [s]: the PI controller's
        memory of a force-free previous step must not carry a long step into
        one."""
        return self.contact_fraction * tc_n

    def _pulse_and_floor(self, dt, tn):
        """Rule 1: the end of the pulse is a step boundary; and the step is
        at least `dtmin`, with a `dt_min_reached` result where it had to be
        raised. The step size carries no tangent."""
        dt = jnp.where(tn < self.t_pulse, jnp.minimum(dt, self.t_pulse - tn), dt)
        dt = jax.lax.stop_gradient(dt)
        result = diffrax.RESULTS.where(
            dt < self.dtmin, diffrax.RESULTS.dt_min_reached, diffrax.RESULTS.successful
        )
        return jnp.maximum(dt, self.dtmin), result

    def _statistics(self, state, keep, x, inv, kappa_in, kappa_out):
        """The next `ControllerState`: the PI memory and the learned fractions,
        and the statistics of accepted steps (impacts, largest overlap and
        closing speed)."""
        overlap = jnp.max(-x.g1, initial=0.0)
        impacts = state.impacts + jnp.where(keep, jnp.sum(x.onset), 0)
        max_overlap = jnp.where(
            keep, jnp.maximum(state.max_overlap, overlap), state.max_overlap
        )
        speed = jnp.max(jnp.where(x.onset, x.closing, 0.0), initial=0.0)
        max_speed = jnp.where(keep, jnp.maximum(state.max_speed, speed), state.max_speed)
        prev_inv = jnp.where(keep, jnp.where(inv > 0, inv, 1.0), state.prev_inv)
        return ControllerState(
            prev_inv, kappa_in, kappa_out, impacts, max_overlap, max_speed
        )


# Floor of the power's argument in rule 4 (`_kink_clip`): a zero rate has no kink.
_TINY = 1e-300


def _quantize(dt):
    """dt [s] rounded down to 24 significant bits.

    Reverse mode recomputes the forward steps from checkpoints in a separately
    compiled loop whose round-off differs from the forward pass's in the last
    bits; the step grid must not follow it, or the recomputed steps are not
    the steps taken, and the derivative is wrong (measured on 1 granule,
    0.05 s: d r_ps / d d0 3e-4 .. 8 % off forward mode, d r_pid / d d0 up to
    2.7x on a frozen grid with 4 checkpoints, depending on the number of
    checkpoints; 4e-13 there with this rounding). Costs at most 6e-8 of a step.
    Done on the bits (float64: the low 28 of the 52 fraction bits cleared),
    which for dt >= 0 is `floor(dt / q) q` with `q = 2^(floor(log2 dt) - 24)`
    without a libm call; not differentiable (dt is a constant of the step).
    """
    dt = jax.lax.stop_gradient(dt)
    if jnp.result_type(dt) != jnp.float64:
        q = jnp.exp2(jnp.floor(jnp.log2(jnp.maximum(dt, 1e-300))) - 24.0)
        return jnp.floor(dt / q) * q
    bits = jax.lax.bitcast_convert_type(dt, jnp.int64)
    return jax.lax.bitcast_convert_type(bits & ~((1 << 28) - 1), jnp.float64)
