"""Impulse-corrected velocities: the forward model in a gradient-friendly form.

The damping force `gamma delta^(1/4) delta'` of Eq. 2 has a `delta^(-3/4)`
Jacobian at contact onset: with the raw formulation a Runge-Kutta stage just
past an onset multiplies tangents by ~1e15 (measured: d r_pid / d d0 =
-6e19 /m against a finite difference of -5.8e4 /m, 1 granule, 5 kN, 0.1 s).
Integrating `u = v - B Q / m` with the damping impulse `Q = (4/5) gamma
delta^(5/4)` (`_contact.damping_impulse`) instead leaves every Jacobian
bounded; the solution is the same ODE solution. In 2D the friction force's
share of the damping, `mu tanh(k_s s) Q'`, goes into impulses too.

The models here wrap the forward model (`pidjax._dynamics`) and read its
contact record (`Model1D.contacts`, `Model2D.contacts`) and force laws
(`normal_force`, `damping_impulse`); they add only the change of variables.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.tree_util as jtu

from ._contact import _tanh, damping_impulse, normal_force
from ._dynamics import (
    FlatModel,
    Model1D,
    _pair_incidence,
    _pairs,
    assemble_contacts,
    wall_reaction,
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
        c = self.model.contacts(y)
        Q = damping_impulse(c.delta, c.A, c.m_eff, s.material.alpha_n)
        n = c.n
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
        delta_dot = self.model.contacts(y).delta_dot
        return eqx.tree_at(
            lambda t: (t.P_ps, t.W_vis),
            y,
            (s.P_ps + r_z * z_dot, s.W_vis + jnp.sum(Q * delta_dot)),
        )

    def from_physical(self, y_flat):
        y = self.flat.unravel(y_flat)
        imp, r_z, Q = self._impulses(y)
        delta_dot = self.model.contacts(y).delta_dot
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
        delta_ddot = self.model.contacts(acc).delta_dot  # linear in (z', v)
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
        c = self.model.contacts(s)
        sigma, normal, tangent = c.slip, c.normal, c.tangent
        Q = damping_impulse(c.delta, c.A, c.m_eff, mat.alpha_n)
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
        c = self.model.contacts(y)
        delta_dot, slip = c.delta_dot, c.slip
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
        c = self.model.contacts(y)
        delta_dot, slip = c.delta_dot, c.slip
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
        c = self.model.contacts(y)
        slip, normal, tangent = c.slip, c.normal, c.tangent
        nf = normal_force(c.delta, c.delta_dot, c.A, c.m_eff, mat.alpha_n)
        elastic = nf.elastic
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
            lambda q: self.model.contacts(q)[1:3], (y,), (ydot,)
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
