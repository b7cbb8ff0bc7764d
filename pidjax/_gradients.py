"""Pathwise derivatives of the paper's measures through the solve.

What is differentiated. `simulate_ad` is `simulate` with a chosen AD mode:
the derivative returned is that of the *numerical* solution, on its own
adaptive step grid (step sizes are excluded from differentiation), of every
output of `pidjax.metrics`, with respect to any array leaf of the scene (the
clearances `d0`, `dv`, the material constants `E`, `alpha_n`, `mu`, ...) and
to the shock amplitude `F0`. Two measures make that derivative a good one
(both measured, see docs/gradients.md):

1. *Impulse-corrected velocities* (`ImpulseFlatModel`, `ImpulseFlatModel2D`). The
   damping force `gamma delta^(1/4) delta'` has a `delta^(-3/4)` Jacobian at
   contact onset: with the raw formulation a stage just past an onset
   multiplies tangents by ~1e15 (measured: d r_pid / d d0 = -6e19 /m against a
   finite difference of -5.8e4 /m, 1 granule, 5 kN, 0.1 s). Integrating
   `u = v - B Q / m` with `Q = (4/5) gamma delta^(5/4)` instead leaves every
   Jacobian bounded; the solution is the same ODE solution. In 2D the
   friction force's share of the damping, `mu tanh(k_s s) Q'`, goes into
   impulses too.
2. *Step ends that move with contact events* (`TangentController`). On a
   frozen grid a change of a parameter slides each onset through the stages
   of the step that opens the contact, and the derivative was wrong by 10 %
   (same case). Step ends inside an event step carry the tangent of the
   predicted event time, and entry and exit steps are kept to 1e-4 of the
   Hertz time: then 1e-4 against central differences.

Verified (tests/test_gradients.py, 1e-4 against central differences): 1
granule in d0, F0, E, alpha_n; the 3-granule stack in mu and d0 before the
top granule reaches the ceiling; one 2D granule against walls and ceiling
in d0 and dv (within the differences' own spread, 5e-5, because step ends
carry the tangent of the event ahead: with the last event's, d r_ps / d d0
there is 1.6e-4 off); with the top
granule of the stack against the ceiling, dv to 6e-5 (tested at 5e-4,
the central differences' own noise there; 1.4e-2 before the friction
impulses). docs/gradients.md has the tables.

Modes. `mode="forward"` (jax.jvp / jacfwd; suits 1-2 parameters, memory of
one forward solve per tangent) uses `ForwardAdjoint`, a plain while loop.
`mode="reverse"` (jax.grad / jacrev) uses `CheckpointAdjoint(checkpoints)`,
diffrax's `RecursiveCheckpointAdjoint` with few checkpoints for the loop that
writes a step's samples, by default with one checkpoint per step attempt
(and a step budget of at most `MAX_CHECKPOINTS` = 2^17 attempts):
with fewer, the backward pass recomputes runs of steps in its own compiled
loop, and the step grid (rounded to 24 bits by the controller, so that
last-bit round-off rarely moves it) must come out the same as the forward
pass's. Reverse and forward mode agree to the grid's noise (<= 7e-6;
3.4e-3 before both measures, docs/gradients.md).
Forward mode is the cheaper for 1-2 parameters; at 3 the two are about
even (docs/gradients.md, over the values-only `simulate_ad`:
1 granule over 10 s, forward mode 1.8x for 1 parameter, 3.2x for 3, reverse
mode 3.9x for one measure; 3 granules over 0.3 s 2.0x, 4.4x and 3.9x; that
primal costs 1.7x and 5.6x `simulate`).

Chaos. The dynamics is chaotic: pathwise derivatives grow exponentially with
the horizon and impact count (`gradient_growth`, docs/figures/
gradient_growth.png); over long horizons they are exact derivatives of a
function that is useless to optimise. Use them where the objective is
smooth (short horizons, few impacts), or average over an ensemble.

Public: `measure_grad`, `measure_fn`, `simulate_ad`, `MeasureGrad`,
`ForwardAdjoint`, `CheckpointAdjoint`, `DIFFERENTIABLE_MEASURES`.
"""

from __future__ import annotations

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import jax.tree_util as jtu

from . import _diffrax_compat
from ._contact import _safe_pow, _tanh, normal_force
from ._controller import ContactAwareController
from ._dynamics import (
    FlatModel,
    HalfSineShock,
    Model1D,
    _pair_incidence,
    _pairs,
    assemble_contacts,
    make_model,
    wall_reaction,
)
from ._integrate import _INPUT_MESSAGES, Solution, _input_flags, _make_controller, _solution
from ._metrics import METRIC_KEYS, metrics
from ._scene import Scene1D
from ._solver import LawsonDopri5

# The float-valued metrics (solver counts have no derivative).
DIFFERENTIABLE_MEASURES = tuple(
    k for k in METRIC_KEYS if k not in ("steps", "rejected_steps", "impacts")
)

# Bound on the fold factor of the 2D friction impulses (`ImpulseFlatModel2D._inv_q_cap`).
FOLD_MARGIN = 0.9


def _inverse_no_pivot(A):
    """`A^-1` by Gauss-Jordan elimination without pivoting: one rank-1 update
    of the (n, 2n) tableau `[A | I]` per column.

    For the friction-impulse system `I - M^-1 S^T diag(b) S` of
    `ImpulseFlatModel2D.interaction` only: it is `M^-1/2 (I - G) M^1/2` with
    `G` symmetric, eigenvalues in [0, FOLD_MARGIN], and a diagonal similarity
    keeps the leading principal minors, so the pivots are those of the SPD
    `I - G`, all >= 1 - FOLD_MARGIN = 0.1: no pivoting is needed.

    A `fori_loop` over the columns, not a Python loop: the same run time, and
    the 3-granule forward-mode gradient compiled in 88 s against 111 s
    unrolled (97 s with `jnp.linalg.solve`; ad hoc).
    """
    n = A.shape[0]
    tab = jnp.concatenate([A, jnp.eye(n, dtype=A.dtype)], axis=1)

    def eliminate(k, tab):
        row = jax.lax.dynamic_index_in_dim(tab, k, 0, keepdims=False)
        col = jax.lax.dynamic_index_in_dim(tab, k, 1, keepdims=False)
        col = col - (jnp.arange(n) == k)  # row k becomes row / pivot
        return tab - col[:, None] * (row / row[k])[None, :]

    return jax.lax.fori_loop(0, n, eliminate, tab)[:, n:]


@jax.custom_jvp
def _fold_solve(A, b):
    """`A^-1 b` for the friction-impulse system (`_inverse_no_pivot`).

    Cheaper than `jnp.linalg.solve` (LAPACK through custom calls) at this
    size, and its JVP reuses the inverse: `d(A^-1 b) = A^-1 (db - dA x)`.
    The primal forms the full inverse too, not just `[A | b]`'s elimination:
    then values with and without a derivative come from the same operations,
    and the adaptive grid, which follows round-off, stays the same.
    """
    return _inverse_no_pivot(A) @ b


@_fold_solve.defjvp
def _fold_solve_jvp(primals, tangents):
    A, b = primals
    dA, db = tangents
    inv = _inverse_no_pivot(A)
    x = inv @ b
    return x, inv @ (db - dA @ x)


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


def _stop(tree):
    """`lax.stop_gradient` on the array leaves of a pytree, other leaves kept."""
    return jtu.tree_map(lambda x: jax.lax.stop_gradient(x) if eqx.is_array(x) else x, tree)


class _ImpulseModel(eqx.Module):
    """What the 1D and 2D impulse-corrected models share: the flat model they
    wrap, the map back to physical states, and the solver/controller interface
    (evaluated on physical states)."""

    flat: FlatModel

    @property
    def model(self):
        return self.flat.model

    @property
    def flow(self):
        return self.flat.flow

    @property
    def scene(self):
        return self.flat.scene

    def to_physical(self, yt):
        return jax.flatten_util.ravel_pytree(self.to_physical_tree(yt))[0]

    def vector_field(self, t, yt):
        lin = jax.flatten_util.ravel_pytree(self.model.linear_part(self.flat.unravel(yt)))[
            0
        ]
        return lin + self.interaction(t, yt)

    def free_flow(self, yt, h):
        return self.flat.flow(yt, h)

    def contact_gaps(self, yt):
        return self.model.contact_gaps(self._kinematic(yt))

    def gap_acceleration_bound(self, y0, y1, h):
        return self.model.gap_acceleration_bound(
            self._kinematic(y0), self._kinematic(y1), h
        )

    def error_scales(self):
        return self.flat.error_scales()


class ImpulseFlatModel(_ImpulseModel):
    """A 1D model integrated in impulse-corrected velocities (gradient-friendly).

    The damping force of a contact, `D = gamma delta^(1/4) delta'`, is the time
    derivative of `Q = (4/5) gamma delta^(5/4)`. Its Jacobian carries
    `delta^(-3/4)`, integrable but unbounded at contact onset: a Runge-Kutta
    stage just past an onset multiplies tangents by it, and the derivative of
    the numerical solution (what `jax.grad` returns) is then wrong by O(1) on
    the step that opens a contact, although the solution itself is accurate.
    Here the state carries `u = v - B Q / m` (granules and PS) instead of the
    velocities, so that `u' = (elastic + shock) / m` and `x' = u + B Q / m`:
    every Jacobian is bounded (worst `delta^(1/4)`). The ledger channels that
    integrate damping power are corrected the same way (integration by parts):
    `P~ = P_ps - R_z z'` and `W~ = W_vis - sum Q delta'`. The solution is the
    same ODE solution; `to_physical` maps back, and every output is physical.
    """

    elastic: Model1D  # the same model with alpha_n = 0: elastic contact forces

    @classmethod
    def build(cls, model: Model1D):
        flat, y0 = FlatModel.build(model)
        scene = model.scene
        mat = eqx.tree_at(
            lambda m: m.alpha_n, scene.material, jnp.zeros_like(scene.material.alpha_n)
        )
        elastic = Model1D(
            scene=eqx.tree_at(lambda s: s.material, scene, mat), shock=model.shock
        )
        self = cls(flat=flat, elastic=elastic)
        return self, self.from_physical(y0)

    def _impulses(self, y):
        """Per-body damping impulses: granules (N,) [N s], PS [N s]; and Q (C,)."""
        s = self.scene
        N = s.n_granules
        delta, _, A, m_eff, _, n = self.model._candidates(y)
        gamma = s.material.alpha_n * jnp.sqrt(m_eff * A)
        Q = 0.8 * gamma * _safe_pow(delta, 1.25)
        q_left, q_right, q_pair = Q[:N], Q[N : 2 * N], Q[2 * N :]
        i, j = _pairs(N)
        imp = (q_left - q_right).at[i].add(-q_pair * n).at[j].add(q_pair * n)
        return imp, jnp.sum(q_right - q_left), Q

    def _velocities(self, s):
        """Physical (z', v) of a transformed state pytree."""
        imp, r_z, _ = self._impulses(s)
        return s.z_dot + r_z / self.scene.ps.m, s.vel + imp / self.scene.masses

    def _kinematic(self, yt):
        """Physical positions and velocities of a flat transformed state; the
        ledger channels left transformed (the gaps and the controller need no
        more, and the ledger's map costs a candidate pass)."""
        s = self.flat.unravel(yt)
        return eqx.tree_at(lambda t: (t.z_dot, t.vel), s, self._velocities(s))

    def to_physical_tree(self, yt):
        s = self.flat.unravel(yt)
        z_dot, vel = self._velocities(s)
        _, r_z, Q = self._impulses(s)
        y = eqx.tree_at(lambda t: (t.z_dot, t.vel), s, (z_dot, vel))
        _, delta_dot, *_ = self.model._candidates(y)
        return eqx.tree_at(
            lambda t: (t.P_ps, t.W_vis),
            y,
            (s.P_ps + r_z * z_dot, s.W_vis + jnp.sum(Q * delta_dot)),
        )

    def from_physical(self, y_flat):
        y = self.flat.unravel(y_flat)
        imp, r_z, Q = self._impulses(y)
        _, delta_dot, *_ = self.model._candidates(y)
        s = eqx.tree_at(
            lambda t: (t.z_dot, t.vel, t.P_ps, t.W_vis),
            y,
            (
                y.z_dot - r_z / self.scene.ps.m,
                y.vel - imp / self.scene.masses,
                y.P_ps - r_z * y.z_dot,
                y.W_vis - jnp.sum(Q * delta_dot),
            ),
        )
        return jax.flatten_util.ravel_pytree(s)[0]

    def interaction(self, t, yt):
        s = self.flat.unravel(yt)
        ps = self.scene.ps
        imp, r_z, Q = self._impulses(s)
        y = self.to_physical_tree(yt)
        g = self.model.interaction(t, y)  # full forces (accelerations)
        g_el = self.elastic.interaction(t, y)  # elastic contact forces + shock
        z_acc = g.z_dot - (ps.K * y.z + ps.C * y.z_dot) / ps.m
        acc = eqx.tree_at(lambda a: (a.z_dot, a.vel), y, (z_acc, g.vel))
        _, delta_ddot, *_ = self.model._candidates(acc)  # linear in (z', v)
        out = eqx.tree_at(
            lambda a: (a.z, a.z_dot, a.pos, a.vel, a.E_in, a.P_ps, a.W_vis),
            g,
            (
                r_z / ps.m,
                g_el.z_dot - ps.C * r_z / ps.m**2,
                imp / self.scene.masses,
                g_el.vel,
                g.E_in,
                g_el.P_ps - r_z * z_acc,
                -jnp.sum(Q * delta_ddot),
            ),
        )
        return jax.flatten_util.ravel_pytree(out)[0]


class ImpulseFlatModel2D(_ImpulseModel):
    """`ImpulseFlatModel` for 2D scenes: normal damping *and* its share of
    friction moved into impulses.

    Eq. 2's friction `f = mu |N| tanh(k_s s)` (s the slip) carries the damping
    part of the normal force, `mu tanh(k_s s) Q'` with `Q = (4/5) gamma
    delta^(5/4)`, whose Jacobian has the same `delta^(-3/4)` as the normal
    damping (measured: with it left in the force, one 2D granule's
    d r_ps / d d0 was 1.3e-2 off central differences; 1.3e-4 with alpha_n = 0).
    So each contact c carries two impulses, on its first body

        J_c = -(Q_c n_c + P_c t_c),   P_c = mu B(Q_c) tanh(k_s sigma_c),

    and the state holds `u = v - sum J / m`, `w = omega - L / I` (`L` the
    friction's angular impulses `-R sum P`) and `u_z = z' - R_z / m_ps` (`R_z`
    the x-impulse of the walls). `sigma` is the slip computed from (u, w,
    u_z), not from the physical velocities: then the map back to physical
    states is explicit, and the price is paid in the vector field, where
    `P'` holds `sigma'`, i.e. the transformed accelerations themselves.
    `B(Q) = Q / (1 + Q / Q*)` (`_inv_q_cap`) rather than Q, or that map
    folds at fast impacts. The friction left in the force,

        f~ = f - P' = mu tanh(k_s s) A delta^(3/2) + mu tanh(k_s s) (|N| - N)
             + mu Q' (tanh(k_s s) - B'(Q) tanh(k_s sigma))
             - mu B(Q) k_s sech^2(k_s sigma) sigma',

    is affine in the accelerations through `sigma'`: one linear system of
    size 3 N + 1 per evaluation (identity out of contact). Every Jacobian is
    bounded (`s - sigma` and `1 - B'` are O(Q)) except the `|N| - N` term,
    nonzero only where the damping pulls at the end of a restitution. The
    pair normals and tangents turn: `-D n - P' t = -d(Q n + P t)/dt + Q n' +
    P t'`.
    Ledger: `P~ = P_ps - R_z z'`, `W~_vis = W_vis - sum Q delta'`, `W~_f =
    W_f - sum P s`; `to_physical` maps back.
    """

    @classmethod
    def build(cls, model):
        flat, y0 = FlatModel.build(model)
        self = cls(flat=flat)
        return self, self.from_physical(y0)

    def _impulses(self, s):
        """Impulses of a transformed state pytree s: granules (N, 2) [N s], PS
        x-impulse [N s], granule angular impulses (N,) [N m s], and per
        contact Q (C,) and P (C,) [N s] and the transformed slip sigma [m/s]."""
        mat = self.scene.material
        delta, _, sigma, normal, tangent, A, m_eff, _ = self.model._candidates(s)
        gamma = mat.alpha_n * jnp.sqrt(m_eff * A)
        Q = 0.8 * gamma * _safe_pow(delta, 1.25)
        x = Q * self._inv_q_cap()
        P = mat.mu * (Q / (1.0 + x)) * _tanh(mat.k_s * sigma, self.model.tanh_exp)
        imp, r_z, ang = assemble_contacts(
            -(Q[:, None] * normal + P[:, None] * tangent), P, self.scene.radii
        )
        return imp, r_z, ang, Q, P, sigma, x

    def _inv_q_cap(self):
        """`1 / Q*` [1/(N s)]: the friction impulse takes `B(Q) = Q / (1 + Q / Q*)`.

        With `B = Q`, the map from (u, w, u_z) back to the physical velocities
        has the Jacobian `I - M^-1 S^T D S`, `D = diag(mu k_s B sech^2(k_s
        sigma))`, S the slips' Jacobian: it folds once the spectral radius of
        `D S M^-1 S^T` reaches 1 (measured: 3 granules at 1e5 N gave NaN), and
        at a 1 m/s impact of two paper granules `mu k_s Q |S M^-1 S^T|` is
        already ~0.5. B has `B'(0) = 1`, which is all that removes the
        `delta^(-3/4)` at onset, and stays below Q*, chosen so that the row
        sums of `D S M^-1 S^T` stay below `FOLD_MARGIN`: each entry is at most
        `1/m + R^2/I = 3.5/m` per shared granule, a granule touches at most 2
        walls and min(N - 1, 6) granules at once (6: equal discs in the plane),
        a pair contact shares its two granules' contacts, and the PS couples
        the 2N floor and ceiling slips through `1/m_ps`.
        """
        sc = self.scene
        N, mat, R = sc.n_granules, sc.material, sc.radii
        kissing = jnp.where(jnp.max(R) == jnp.min(R), 6, N - 1)
        per_granule = jnp.minimum(N - 1, kissing) + 2
        w = 2.0 * per_granule * jnp.max(3.5 / sc.masses) + 2.0 * N / sc.ps.m
        return mat.mu * mat.k_s * w / FOLD_MARGIN

    def _physical(self, s, imp, r_z, ang):
        """The physical velocities of a transformed state, ledger untouched."""
        sc = self.scene
        return eqx.tree_at(
            lambda t: (t.z_dot, t.vel, t.spin),
            s,
            (
                s.z_dot + r_z / sc.ps.m,
                s.vel + imp / sc.masses[:, None],
                s.spin + ang / self.model.inertia,
            ),
        )

    def _kinematic(self, yt):
        """As `ImpulseFlatModel._kinematic`."""
        s = self.flat.unravel(yt)
        imp, r_z, ang, *_ = self._impulses(s)
        return self._physical(s, imp, r_z, ang)

    def to_physical_tree(self, yt):
        s = self.flat.unravel(yt)
        imp, r_z, ang, Q, P, *_ = self._impulses(s)
        y = self._physical(s, imp, r_z, ang)
        _, delta_dot, slip, *_ = self.model._candidates(y)
        return eqx.tree_at(
            lambda t: (t.P_ps, t.W_vis, t.W_f),
            y,
            (
                s.P_ps + r_z * y.z_dot,
                s.W_vis + jnp.sum(Q * delta_dot),
                s.W_f + jnp.sum(P * slip),
            ),
        )

    def from_physical(self, y_flat):
        """Transformed state of a physical one. Exact where no contact is
        closed (Q = 0: then u = v), which scene validation guarantees at
        t = 0 (no initial overlap); otherwise P is taken at the physical slip."""
        y = self.flat.unravel(y_flat)
        imp, r_z, ang, Q, P, *_ = self._impulses(y)
        _, delta_dot, slip, *_ = self.model._candidates(y)
        sc = self.scene
        s = eqx.tree_at(
            lambda t: (t.z_dot, t.vel, t.spin, t.P_ps, t.W_vis, t.W_f),
            y,
            (
                y.z_dot - r_z / sc.ps.m,
                y.vel - imp / sc.masses[:, None],
                y.spin - ang / self.model.inertia,
                y.P_ps - r_z * y.z_dot,
                y.W_vis - jnp.sum(Q * delta_dot),
                y.W_f - jnp.sum(P * slip),
            ),
        )
        return jax.flatten_util.ravel_pytree(s)[0]

    def _slip_jacobian(self, tangent):
        """`S` (C, 3N + 1): d slip / d (z', v (N, 2) row-major, omega (N,)).

        The slips are linear in the velocities: a wall's `t . (v - (z', 0)) +
        R omega`, a pair's `t . (v_i - v_j) + R_i omega_i + R_j omega_j`.
        """
        sc = self.scene
        N = sc.n_granules
        n_w = 4 * N
        B = jnp.asarray(_pair_incidence(N))
        on = jnp.concatenate([jnp.tile(jnp.eye(N), (4, 1)), B])  # (C, N): +1 / -1
        touch = jnp.concatenate([jnp.tile(jnp.eye(N), (4, 1)), jnp.abs(B)])
        s_vel = (on[:, :, None] * tangent[:, None, :]).reshape(on.shape[0], 2 * N)
        s_z = jnp.concatenate([-tangent[:n_w, 0], jnp.zeros(on.shape[0] - n_w)])
        return jnp.concatenate([s_z[:, None], s_vel, touch * sc.radii], axis=1)

    def interaction(self, t, yt):
        s = self.flat.unravel(yt)
        sc = self.scene
        ps, mat, N = sc.ps, sc.material, sc.n_granules
        n_w = 4 * N
        imp, r_z, ang, Q, P, sigma, x = self._impulses(s)
        y = self._physical(s, imp, r_z, ang)
        g = self.model.interaction(t, y)  # physical rates, full forces
        delta, delta_dot, slip, normal, tangent, A, m_eff, _ = self.model._candidates(y)
        nf = normal_force(delta, delta_dot, A, m_eff, mat.alpha_n)
        elastic = A * _safe_pow(delta, 1.5)
        S = self._slip_jacobian(tangent)
        inv_mass = jnp.concatenate(
            [
                jnp.reshape(1.0 / ps.m, (1,)),
                jnp.repeat(1.0 / sc.masses, 2),
                1.0 / self.model.inertia,
            ]
        )
        th_s = _tanh(mat.k_s * slip, self.model.tanh_exp)
        th_sigma = _tanh(mat.k_s * sigma, self.model.tanh_exp)
        # tanh(k s) - tanh(k sigma) without cancellation: s - sigma is the slip
        # of the impulse velocities, S times them, O(Q).
        kick = jnp.concatenate(
            [jnp.reshape(r_z / ps.m, (1,)), (imp / sc.masses[:, None]).reshape(-1),
             ang / self.model.inertia]
        )  # fmt: skip
        d_th = _tanh(mat.k_s * (S @ kick), self.model.tanh_exp) * (1 - th_s * th_sigma)
        f_free = (
            mat.mu * th_s * elastic
            + mat.mu * th_s * (jnp.abs(nf.total) - nf.total)
            + mat.mu * nf.damping * (d_th + x * (2.0 + x) / (1.0 + x) ** 2 * th_sigma)
        )  # f~ without the sigma' term; 1 - B'(Q) = x (2 + x) / (1 + x)^2
        b = mat.mu * (Q / (1.0 + x)) * mat.k_s * (1.0 - th_sigma**2)

        # The pair normals and tangents turn with the physical motion:
        # n' = (d' - n (n . d')) / r, t' = n' turned by 90 degrees.
        i, j = _pairs(N)
        d = y.pos[j] - y.pos[i]
        r = jnp.sqrt(jnp.sum(d**2, axis=-1))
        r = jnp.where(r > 0, r, 1.0)
        n_p = normal[n_w:]
        dd = y.vel[j] - y.vel[i]
        n_dot = (dd - n_p * jnp.sum(n_p * dd, axis=-1, keepdims=True)) / r[:, None]
        t_dot = jnp.stack([-n_dot[:, 1], n_dot[:, 0]], axis=-1)
        turning = jnp.concatenate(
            [jnp.zeros((n_w, 2)), Q[n_w:, None] * n_dot + P[n_w:, None] * t_dot]
        )
        # sigma' = S a + (t' . (u_i - u_j) for the pairs): a the transformed
        # accelerations (u_z', u', w').
        sigma_turn = jnp.concatenate(
            [jnp.zeros(n_w), jnp.sum(t_dot * (s.vel[i] - s.vel[j]), axis=-1)]
        )
        F = self.model.shock(t)

        def accelerations(f):
            """Transformed (u_z', u', w') (3N + 1,) for friction f~ = f (C,)."""
            force_c = -elastic[:, None] * normal - f[:, None] * tangent + turning
            force, F_d, torque = assemble_contacts(force_c, f, sc.radii)
            a_z = (
                (F + F_d) / ps.m
                - ps.C * r_z / ps.m**2
                - (ps.K * s.z + ps.C * s.z_dot) / ps.m
            )
            a_z = jnp.reshape(a_z, (1,))
            return jnp.concatenate([a_z, (force / sc.masses[:, None]).reshape(-1),
                                    torque / self.model.inertia])  # fmt: skip

        # f~ = f_free - b sigma' and a = accelerations(f~), affine with
        # d a / d f~ = -M^-1 S^T: (I - M^-1 S^T diag(b) S) a = accelerations(
        # f_free - b sigma_turn). Its eigenvalues lie in [1 - FOLD_MARGIN, 1].
        rhs = accelerations(f_free - b * sigma_turn)
        K = inv_mass[:, None] * (S.T @ (b[:, None] * S))
        a = _fold_solve(jnp.eye(K.shape[0]) - K, rhs)
        f = f_free - b * (S @ a + sigma_turn)
        # a is accelerations(f) already; of the rest only F_d, the walls'
        # x-reaction, is needed (the walls' rows of force_c: walls do not turn).
        force_w = -elastic[:n_w, None] * normal[:n_w] - f[:n_w, None] * tangent[:n_w]
        F_d = wall_reaction(force_w, N)
        a_u, a_w = a[1 : 1 + 2 * N].reshape(N, 2), a[1 + 2 * N :]

        # Physical accelerations (raw forces) for the ledger's delta'' and s'.
        zeros = jtu.tree_map(jnp.zeros_like, y)
        z_acc = g.z_dot - (ps.K * y.z + ps.C * y.z_dot) / ps.m
        ydot = eqx.tree_at(
            lambda q: (q.z, q.z_dot, q.pos, q.vel, q.spin),
            zeros,
            (y.z_dot, z_acc, y.vel, g.vel, g.spin),
        )
        _, (delta_ddot, slip_dot) = jax.jvp(
            lambda q: self.model._candidates(q)[1:3], (y,), (ydot,)
        )
        out = eqx.tree_at(
            lambda q: (q.z, q.z_dot, q.pos, q.vel, q.spin, q.P_ps, q.W_vis, q.W_f),
            g,
            (
                r_z / ps.m,
                (F + F_d) / ps.m - ps.C * r_z / ps.m**2,
                imp / sc.masses[:, None],
                a_u,
                a_w,
                (F + F_d) * y.z_dot - r_z * z_acc,
                -jnp.sum(Q * delta_ddot),
                jnp.sum(f * slip) - jnp.sum(P * slip_dot),
            ),
        )
        return jax.flatten_util.ravel_pytree(out)[0]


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
    disc = r**2 - 2.0 * a * g
    sg = jnp.where(g > 0, 1.0, -1.0)
    denom = -sg * r + jnp.sqrt(jnp.where(disc > 0, disc, 0.0))
    valid = (disc > 0) & (denom > 0)
    valid &= ~((jnp.abs(g) < overlap_floor) & (jnp.abs(r) < speed_floor))
    s = jnp.where(valid, 2.0 * jnp.abs(g) / jnp.where(valid, denom, 1.0), jnp.inf)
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


@eqx.filter_jit
def _solve_ad(
    scene,
    F0,
    t0,
    ts,
    tol,
    entry_fraction,
    dtmin,
    *,
    max_steps,
    adjoint,
    formulation,
    track_events=True,
    kappa_max=1e-4,
    onset_ahead=True,
):
    """`pidjax._integrate._solve` with a chosen adjoint, formulation and controller.

    Controller inputs are passed through `stop_gradient`; with
    `track_events`, step ends carry only the tangents of event times
    (`TangentController`).
    """
    model = make_model(scene, HalfSineShock(F0=F0, t0=t0), tanh_exp=jnp.exp)
    flat, y0 = FlatModel.build(model)
    if formulation == "impulse":
        cls = ImpulseFlatModel if isinstance(scene, Scene1D) else ImpulseFlatModel2D
        args, y0 = cls.build(model)
        fn = lambda t, y, a: a.to_physical(y)  # noqa: E731
    else:
        args = flat
        fn = lambda t, y, a: y  # noqa: E731
    solver = LawsonDopri5()
    term = diffrax.ODETerm(lambda t, y, m: m.interaction(t, y))
    # Exact free flight (LawsonDopri5): after a zero-error step, or where every
    # contact is open, the next step goes straight to the next possible onset
    # (`ContactAwareController`), as in `simulate`.
    controller = _make_controller(
        model, flat, tol, t0, entry_fraction, dtmin, exact_free_flight=True
    )
    if track_events:
        controller = TangentController(
            controller, kappa_max=kappa_max, onset_ahead=onset_ahead
        )
    controller = _stop(controller)
    sol = diffrax.diffeqsolve(
        term,
        solver,
        t0=ts[0],
        t1=ts[-1],
        dt0=None,
        y0=y0,
        args=args,
        saveat=diffrax.SaveAt(
            subs=[diffrax.SubSaveAt(ts=ts, fn=fn)], controller_state=True
        ),
        stepsize_controller=controller,
        max_steps=max_steps,
        throw=False,
        adjoint=adjoint,
    )
    # The run-time input checks of `simulate` (an optimiser may drive a traced
    # clearance negative): an error naming the input, never a silent NaN.
    # Checked on the output, not on y0 as `_solve` does: tying y0 to the check
    # changes XLA's round-off, hence the adaptive grid, hence the pathwise
    # derivative by ~2e-5 (measured on d r_ps / d E), and these solves exist
    # for their derivatives.
    flags = _input_flags(scene, F0, t0, tol, entry_fraction, dtmin, ts[-1])
    ys = eqx.branched_error_if(
        sol.ys[0], jnp.any(flags), jnp.argmax(flags), _INPUT_MESSAGES
    )
    return _solution(sol, ys, flat, model, ts=ts, F0=F0, t0=t0)


MODES = ("forward", "reverse")
# Reverse mode's default step budget, one checkpoint per attempt: covers 1
# granule over 10 s (~20 000 attempts) and the 3-granule stack over 2 s
# (~20 000 - 50 000); the buffers take ~37 MiB in 1D and ~80 MiB in 2D
# (docs/gradients.md). Longer runs need `checkpoints=` below `max_steps`: the
# backward pass then recomputes between checkpoints, which the controller's
# 24-bit step sizes mostly keep on the forward grid (4 checkpoints: 6e-6 ..
# 3.3e-4, measured).
MAX_CHECKPOINTS = 2**17


def _adjoint(mode: str, checkpoints):
    if mode == "forward":
        return ForwardAdjoint()
    if mode == "reverse":
        return CheckpointAdjoint(checkpoints=checkpoints)
    raise ValueError(f"mode must be one of {MODES}, got {mode!r}")


def simulate_ad(
    scene,
    *,
    F0,
    t_end: float,
    t0=1e-3,
    fs: float = 2000.0,
    n_samples: int | None = None,
    tol=1e-9,
    mode: str = "forward",
    checkpoints: int | None = None,
    max_steps: int = 400_000,
    formulation: str | None = None,
    track_events: bool = True,
    entry_fraction=0.05,
    dtmin=1e-14,
) -> Solution:
    """`simulate` for differentiation: a `Solution` whose derivatives are good.

    Same physics and sampling as `pidjax.simulate`; never raises on a failed
    solve (check `sol.ok`, also under jit). Differentiate the returned arrays
    with `jax.jvp`/`jax.jacfwd` (`mode="forward"`) or `jax.grad`/`jax.vjp`
    (`mode="reverse"`); the other direction raises.

    Args:
        scene: a `Scene1D` or `Scene2D`, whose array leaves may be traced.
        F0: shock amplitude [N] (may be traced).
        t_end: horizon [s] (may be traced when `n_samples` is given).
        t0: shock duration [s].
        fs: sampling rate [Hz]; samples at 0, 1/fs, ... (ignored with `n_samples`).
        n_samples: if given, `n_samples` samples evenly on [0, t_end]: one
            compilation serves every horizon.
        tol: nondimensional local error tolerance [-] (as `simulate`).
        mode: "forward" or "reverse".
        checkpoints: reverse mode only: step checkpoints of
            `CheckpointAdjoint`. None: one per step attempt, and the step
            budget becomes min(max_steps, `MAX_CHECKPOINTS` = 2^17), so that
            a longer run returns `ok=False` (memory ~ 280 B per checkpoint
            for 1 granule, ~610 B for 3, measured; a smaller `max_steps`
            makes a short run's buffer, and its fixed cost, smaller). With
            fewer checkpoints than step attempts the backward pass recomputes
            steps from the checkpoints in a separately compiled loop, whose
            round-off can still move a step now and then: measured 6e-6 ..
            3.3e-4 off forward mode in d r_ps / d d0 (1 granule, 0.05 s, 4
            checkpoints or diffrax's default), against <= 7e-6 with one per
            attempt (tests/test_gradients.py).
        max_steps: step budget (in reverse mode with `checkpoints=None`,
            at most `MAX_CHECKPOINTS`, and the checkpoint count).
        formulation: "impulse" (default: impulse-corrected velocities,
            `ImpulseFlatModel` / `ImpulseFlatModel2D`, bounded Jacobians at
            onset) or "standard" (the raw velocities, as `simulate`).
        track_events: step ends carry the tangents of contact events
            (`TangentController`); False differentiates on a frozen grid.
        entry_fraction: first step into a contact / Hertz time [-].
        dtmin: smallest step [s].

    Returns:
        A `Solution` (physical states, whatever the formulation).
    """
    if formulation is None:
        formulation = "impulse"
    if formulation not in ("impulse", "standard"):
        raise ValueError(
            f"formulation must be 'impulse' or 'standard', got {formulation!r}"
        )
    dtype = jnp.result_type(float)
    if n_samples is None:
        n = int(round(float(t_end) * fs)) + 1
    else:
        n = int(n_samples)
    if n < 2:
        raise ValueError(f"fewer than 2 samples over t_end = {t_end} s")
    ts = jnp.linspace(0.0, jnp.asarray(t_end, dtype), n)
    if mode == "reverse" and checkpoints is None:
        # As many checkpoints as the step budget: with fewer, equinox sorts and
        # gathers the whole checkpoint buffer after the forward pass (its slots
        # may be out of order once steps outnumber them), ~30 ms at 2^17 slots
        # however few steps were taken (measured; 1 granule, 0.05 s: 25.8 ->
        # 6.6 ms, 21x -> 5.5x the values-only solve; 10 s: 5.4x -> 4.1x).
        max_steps = checkpoints = min(max_steps, MAX_CHECKPOINTS)
    return _solve_ad(
        scene,
        jnp.asarray(F0, dtype),
        jnp.asarray(t0, dtype),
        ts,
        jnp.asarray(tol, dtype),
        jnp.asarray(entry_fraction, dtype),
        jnp.asarray(dtmin, dtype),
        max_steps=max_steps,
        adjoint=_adjoint(mode, checkpoints),
        formulation=formulation,
        track_events=track_events,
    )


def _check_measures(measures):
    if measures is None:
        return DIFFERENTIABLE_MEASURES
    measures = (measures,) if isinstance(measures, str) else tuple(measures)
    bad = [m for m in measures if m not in DIFFERENTIABLE_MEASURES]
    if bad:
        raise ValueError(
            f"measures {bad} are not differentiable metrics; choose from "
            f"{DIFFERENTIABLE_MEASURES}"
        )
    return measures


def measure_fn(scene_fn, *, F0=None, t_end: float, measures=None, envelope="energy", **kw):
    """A pure function `params -> (measures, aux)` to differentiate or vmap.

    Args:
        scene_fn: builds the scene from the design parameters other than F0,
            called as `scene_fn(**params_without_F0)`, e.g.
            `lambda d0, E: paper_scene(1, 1, d0=d0, E=E)`.
        F0: shock amplitude [N], unless params has an "F0" entry.
        t_end: horizon [s].
        measures: metric keys (default `DIFFERENTIABLE_MEASURES`).
        envelope: passed to `metrics`.
        **kw: passed to `simulate_ad` (mode, tol, fs, checkpoints, ...).

    Returns:
        `f(params) -> (dict measure -> scalar, dict(ok=bool, impacts=int,
        steps=int))`, with `params` a dict of scalars.
    """
    measures = _check_measures(measures)

    def f(params):
        params = dict(params)
        amp = params.pop("F0", F0)
        if amp is None:
            raise ValueError("F0: pass F0= or an 'F0' entry in params")
        sol = simulate_ad(scene_fn(**params), F0=amp, t_end=t_end, **kw)
        m = metrics(sol, envelope=envelope)
        aux = {"ok": sol.ok, "impacts": sol.stats.impacts, "steps": sol.stats.steps}
        return {k: m[k] for k in measures}, aux

    return f


class MeasureGrad(eqx.Module):
    """Values and derivatives of measures.

    Attributes:
        values: measure -> value (units of `pidjax.metrics`).
        grads: measure -> parameter -> derivative (measure unit per
            parameter unit, e.g. %/m for d r_pid / d d0).
        ok: the solve succeeded (if False, nothing here is meaningful).
        impacts: contact onsets of the run.
        steps: accepted steps.
    """

    values: dict
    grads: dict
    ok: jax.Array
    impacts: jax.Array
    steps: jax.Array


@eqx.filter_jit
def _measure_grad(f, params, mode):
    if mode == "forward":
        vals, jac, aux = _jacfwd_with_value(f, params)
    else:
        vals, vjp, aux = jax.vjp(f, params, has_aux=True)
        jac = {}
        for k in vals:
            ct = {j: jnp.zeros_like(v) for j, v in vals.items()}
            ct[k] = jnp.ones_like(vals[k])
            (jac[k],) = vjp(ct)
    return MeasureGrad(
        values=vals, grads=jac, ok=aux["ok"], impacts=aux["impacts"], steps=aux["steps"]
    )


def _jacfwd_with_value(f, params):
    names = list(params)
    basis = {
        k: jnp.stack(
            [jnp.asarray(i == j, jnp.result_type(float)) for j in range(len(names))]
        )
        for i, k in enumerate(names)
    }

    def jvp(tangent):
        return jax.jvp(lambda p: f(p), (params,), (tangent,), has_aux=True)

    vals, tans, aux = jax.vmap(jvp, out_axes=(None, 0, None))(basis)
    grads = {m: {k: tans[m][i] for i, k in enumerate(names)} for m in vals}
    return vals, grads, aux


def measure_grad(
    scene_fn,
    params: dict,
    *,
    F0=None,
    t_end: float,
    measures=None,
    mode: str = "forward",
    **kw,
) -> MeasureGrad:
    """Values and pathwise derivatives of metrics w.r.t. named design parameters.

    Differentiates `pidjax.metrics(simulate_ad(scene_fn(**params), F0=...))`
    (see `simulate_ad` for what makes the derivative a good one). Compiled
    once per (scene_fn object, parameter names, options): reuse the same
    `scene_fn` object to avoid recompiling. A `jax.jacfwd` of your own
    function around `simulate(..., differentiable="forward")` is another
    program (other outputs, other tangents), so JAX compiles it separately:
    the two share no compilation within a process. Across processes,
    `pidjax.enable_compilation_cache` keeps each one on disk (Python >= 3.12
    stack).

    Args:
        scene_fn: builds the scene from the parameters other than "F0", e.g.
            `lambda d0: pidjax.paper_scene(1, 1, d0=d0)` or
            `lambda d0, dv, mu: pidjax.paper_scene(3, 1, d0=d0, dv=dv, mu=mu)`.
        params: dict name -> value (SI), e.g. {"d0": 4e-4, "F0": 5e3}; an
            "F0" entry is the shock amplitude [N], the rest go to scene_fn.
        F0: shock amplitude [N] when params has no "F0".
        t_end: horizon [s].
        measures: metric keys, default every float metric
            (`DIFFERENTIABLE_MEASURES`).
        mode: "forward" (jvp per parameter: best for 1-2 parameters;
            checked against central differences) or "reverse" (one backward
            pass per measure, one checkpoint per step attempt by default,
            within a step budget of at most 2^17 attempts (`simulate_ad`);
            agrees with forward mode to the step grid's noise, see the
            module docstring).
        **kw: passed to `simulate_ad`: tol, fs, checkpoints, max_steps,
            track_events, formulation, t0, envelope (to `metrics`).

    Returns:
        A `MeasureGrad`: `values[m]`, `grads[m][p]`, `ok`, `impacts`, `steps`.

    Example:
        >>> import jax; jax.config.update("jax_enable_x64", True)
        >>> import pidjax
        >>> scene_fn = lambda d0: pidjax.paper_scene(1, 1, d0=d0)
        >>> g = pidjax.measure_grad(scene_fn, {"d0": 4e-4, "F0": 5e3}, t_end=0.05,
        ...                         measures=["r_pid"])
        >>> bool(g.ok), sorted(g.grads["r_pid"])
        (True, ['F0', 'd0'])
    """
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    envelope = kw.pop("envelope", "energy")
    dtype = jnp.result_type(float)
    params = {k: jnp.asarray(v, dtype) for k, v in params.items()}
    F0 = None if F0 is None else jnp.asarray(F0, dtype)  # traced: no recompile per F0
    f = _MeasureFn(
        scene_fn,
        F0,
        float(t_end),
        _check_measures(measures),
        envelope,
        tuple(sorted(dict(kw, mode=mode).items())),
    )
    return _measure_grad(f, params, mode)


class _MeasureFn(eqx.Module):
    """`measure_fn` as a hashable module, so `filter_jit` caches it."""

    scene_fn: object = eqx.field(static=True)
    F0: object
    t_end: float = eqx.field(static=True)
    measures: tuple = eqx.field(static=True)
    envelope: str = eqx.field(static=True)
    options: tuple = eqx.field(static=True)

    def __call__(self, params):
        f = measure_fn(
            self.scene_fn, F0=self.F0, t_end=self.t_end, measures=self.measures,
            envelope=self.envelope, **dict(self.options),
        )  # fmt: skip
        return f(params)


@eqx.filter_jit
def _growth_point(scene_fn, name, params, F0, t_end, n_samples, tol, rel_steps):
    dtype = jnp.result_type(float)

    def f(x):
        p = dict(params, **{name: x})
        amp = p.pop("F0", F0)
        sol = simulate_ad(scene_fn(**p), F0=amp, t_end=t_end, n_samples=n_samples, tol=tol)
        m = metrics(sol)
        return jnp.stack([m["r_pid"], m["bandwidth_ps"]]), (sol.stats.impacts, sol.ok)

    x0 = jnp.asarray(params[name], dtype)
    val, tan, (impacts, ok) = jax.jvp(f, (x0,), (jnp.ones_like(x0),), has_aux=True)
    fds = []
    for r in rel_steps:
        h = jnp.abs(x0) * r
        fds.append((f(x0 + h)[0] - f(x0 - h)[0]) / (2 * h))
    return val, tan, jnp.stack(fds), impacts, ok


def gradient_growth(
    horizons,
    *,
    scene_fn=None,
    params=None,
    name: str = "d0",
    F0=5e3,
    n_samples: int = 2001,
    tol=1e-9,
    rel_steps=(1e-5, 1e-7),
):
    """How the pathwise derivative grows with the horizon (the chaos argument).

    For each horizon T: `r_pid` and `bandwidth_ps` over [0, T] (n_samples
    samples: one compilation for every T), their forward-mode derivatives in
    `name`, central differences at the relative steps `rel_steps`, and the
    impact count. Where the dynamics is smooth all agree; past a few
    Lyapunov times the pathwise derivative grows exponentially and the
    differences stop converging.

    Args:
        horizons: horizons [s].
        scene_fn: scene from the parameters other than F0 (default 1 granule,
            Config 1: `lambda d0: paper_scene(1, 1, d0=d0)`).
        params: parameter values (default {"d0": 4e-4}).
        name: the parameter differentiated.
        F0: shock amplitude [N] (unless params has "F0").
        n_samples: samples per run.
        tol: solver tolerance.
        rel_steps: relative steps of the central differences.

    Returns:
        dict of numpy arrays: "horizon" (T,), "value" (T, 2), "pathwise"
        (T, 2), "fd" (T, len(rel_steps), 2), "impacts" (T,), "ok" (T,);
        the last axis is (r_pid [%], bandwidth_ps [rad/s]), derivatives per
        unit of `name`.
    """
    import numpy as np

    if scene_fn is None:
        scene_fn = _default_growth_scene
    params = {"d0": 4e-4} if params is None else dict(params)
    dtype = jnp.result_type(float)
    params = {k: jnp.asarray(v, dtype) for k, v in params.items()}
    out = {k: [] for k in ("value", "pathwise", "fd", "impacts", "ok")}
    for T in horizons:
        val, tan, fd, imp, ok = _growth_point(
            scene_fn, name, params, F0, jnp.asarray(T, dtype), n_samples,
            jnp.asarray(tol, dtype), tuple(rel_steps),
        )  # fmt: skip
        for k, v in zip(out, (val, tan, fd, imp, ok)):
            out[k].append(np.asarray(v))
    res = {k: np.stack(v) for k, v in out.items()}
    res["horizon"] = np.asarray(horizons, dtype=float)
    return res


def _default_growth_scene(d0):
    from ._scene import paper_scene

    return paper_scene(1, 1, d0=d0)


def _simulate_differentiable(scene, *, n, throw, solver, **kw):
    """`simulate(..., differentiable=mode)`: `simulate_ad` with simulate's `throw`."""
    from ._integrate import _raise_if_failed

    if solver != "lawson5":
        raise ValueError(f"differentiable runs use solver='lawson5', got {solver!r}")
    sol = simulate_ad(scene, n_samples=n, **kw)
    if throw:
        hints = {}
        if kw.get("mode") == "reverse" and kw.get("max_steps", 0) > MAX_CHECKPOINTS:
            hints["max_steps_reached"] = (
                f" (reverse mode's step budget: {MAX_CHECKPOINTS} attempts, one "
                "checkpoint each; for longer runs use pidjax.simulate_ad(..., "
                "mode='reverse', checkpoints=...), which recomputes between "
                "checkpoints)"
            )
        _raise_if_failed(sol, hints=hints)
    return sol
