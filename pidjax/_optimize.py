"""Gradients of the paper's measures, smoothed design objectives, and container design.

Scratch version (solve + impulse formulation); the rest follows.
"""

from __future__ import annotations

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import jax.tree_util as jtu

from ._contact import _safe_pow
from ._controller import ContactAwareController
from ._dynamics import FlatModel, HalfSineShock, Model1D, make_model
from ._energy import ledger_from_states
from ._integrate import Solution, SolverStats
from ._scene import Scene1D
from ._solver import LawsonDopri5


def _stop(tree):
    """`lax.stop_gradient` on the array leaves of a pytree, other leaves kept."""
    return jtu.tree_map(lambda x: jax.lax.stop_gradient(x) if eqx.is_array(x) else x, tree)


class ImpulseFlatModel(eqx.Module):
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

    flat: FlatModel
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

    @property
    def model(self):
        return self.flat.model

    @property
    def flow(self):
        return self.flat.flow

    @property
    def scene(self):
        return self.flat.scene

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

    def to_physical(self, yt):
        return jax.flatten_util.ravel_pytree(self.to_physical_tree(yt))[0]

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

    def vector_field(self, t, yt):
        lin = jax.flatten_util.ravel_pytree(self.model.linear_part(self.flat.unravel(yt)))[
            0
        ]
        return lin + self.interaction(t, yt)

    def free_flow(self, yt, h):
        return self.flat.flow(yt, h)

    def contact_gaps(self, yt):
        return self.model.contact_gaps(self.to_physical_tree(yt))

    def gap_acceleration_bound(self, y0, y1, h):
        return self.model.gap_acceleration_bound(
            self.to_physical_tree(y0), self.to_physical_tree(y1), h
        )

    def error_scales(self):
        return self.flat.error_scales()


class TangentController(ContactAwareController):
    """The contact-aware controller with entry and exit steps capped at `kappa_max`.

    Reverse-mode AD differentiates the numerical solution on its step grid.
    The step that opens (or closes) a contact sees a Jacobian that is only
    Hölder in time (elastic: `delta^(1/2)`), so its tangent error is of order
    `(h / t_c)^(3/2)` while its state error is `(h / t_c)^(5/2)`: a step the
    error control accepts for the solution can be too long for its
    derivative. Capping the learned entry/exit fractions keeps that error
    below 1e-4 of the contact's own sensitivity.
    """

    kappa_max: float = 1e-3

    def adapt_step_size(self, *args):
        keep, tn, t_next, jump, state, result = super().adapt_step_size(*args)
        prev_inv, k_in, k_out, *rest = state
        k_in = jnp.minimum(k_in, self.kappa_max)
        k_out = jnp.minimum(k_out, self.kappa_max)
        return keep, tn, t_next, jump, (prev_inv, k_in, k_out, *rest), result


def _pairs(n):
    from ._dynamics import _pairs as p

    return p(n)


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
    kappa_max=None,
):
    """`pidjax._integrate._solve` with a chosen adjoint and formulation.

    Step control is excluded from differentiation (every controller input is
    passed through `stop_gradient`), so the derivative is that of the
    numerical solution on its own step grid.
    """
    model = make_model(scene, HalfSineShock(F0=F0, t0=t0))
    flat, y0 = FlatModel.build(model)
    if formulation == "impulse":
        args, y0 = ImpulseFlatModel.build(model)
        fn = lambda t, y, a: a.to_physical(y)  # noqa: E731
    else:
        args = flat
        fn = lambda t, y, a: y  # noqa: E731
    solver = LawsonDopri5()
    term = diffrax.ODETerm(lambda t, y, m: m.interaction(t, y))
    m_eff, R_eff, E_eff = model.contact_constants()
    cls = ContactAwareController if kappa_max is None else TangentController
    extra = {} if kappa_max is None else {"kappa_max": kappa_max}
    controller = cls(
        **extra,
        tol=tol,
        scales=flat.error_scales(),
        t_pulse=t0,
        m_eff=m_eff,
        R_eff=R_eff,
        E_eff=E_eff,
        speed_floor=1e-3 * model.velocity_scale(),
        overlap_floor=1e-6 * model.length_scale(),
        entry_fraction=entry_fraction,
        dtmin=dtmin,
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
    states = jax.vmap(flat.unravel)(sol.ys[0])
    *_, impacts, max_overlap, max_speed = sol.controller_state
    stats = SolverStats(
        steps=sol.stats["num_accepted_steps"],
        rejected_steps=sol.stats["num_rejected_steps"],
        impacts=impacts,
        max_overlap=max_overlap,
        max_impact_speed=max_speed,
        result=sol.result,
    )
    return Solution(
        ts=ts,
        z=states.z,
        z_dot=states.z_dot,
        positions=states.pos,
        velocities=states.vel,
        spins=getattr(states, "spin", None),
        ledger=ledger_from_states(model, states),
        stats=stats,
        scene=scene,
        F0=F0,
        t0=t0,
    )


_ = Scene1D
