"""The solver and the step controller a run is built with.

`_make_solver` names the solver and its term, `_controller_settings` the
controller fields each solver sets beyond the defaults, `_make_controller`
the `ContactAwareController` of a model; shared by the fast solve
(`pidjax._integrate._solve`) and the differentiable one
(`pidjax._differentiable._solve_ad`).
"""

from __future__ import annotations

import diffrax
import jax.numpy as jnp

from ._contact import hertz_constant
from ._controller import ContactAwareController
from ._scene import Scene2D
from ._solver import LawsonDopri5, LawsonDopri8, LawsonDopri85

# PI coefficients of the step controller where they differ from its defaults
# (pcoeff 0.4, icoeff 0.3). For lawson8 a less damped controller takes 8-22 %
# fewer attempts at an equal or smaller energy residual (means over F0 = 4.9,
# 5.0, 5.1, 5.2 kN; 3 granules 2 s and 1 granule Config 2 10 s; tol 3e-10:
# 13 262 vs 15 620 attempts, residual 3.6e-11 vs 4.9e-11, and 12 812 vs
# 16 445, 6.9e-11 vs 9.5e-11; tol 1e-11: -8 % / -14 %, residual as before;
# tol 1e-8: -13 % / -18 %, residual 1.1-1.6x). The same change made lawson5's
# and dopri8's residuals 2-10x larger for 13-20 % fewer attempts: they keep
# the defaults. (Ad-hoc scans of (0.4, 0.3), (0.2, 0.6), (0.1, 0.9), (0.3,
# 0.6), (0.2, 0.8), (0, 1).)
_PI_COEFFS = {"lawson8": {"pcoeff": 0.2, "icoeff": 0.6}}
_PI_COEFFS["lawson85"] = _PI_COEFFS["lawson8"]

# In 2D scenes the 8th-order solvers also get the controller's rule 4 (land
# on the friction kink at the end of a restitution, `_kink_coeff`) and a
# rejected step shrunk by Dopri8's error law (`reject_order`). On lawson8,
# 3 granules, 2 s, 8 shock amplitudes 4.8-5.2 kN: 13 177 -> 12 277 step
# attempts at the largest residual 5e-11 (interpolated between tolerances),
# rejections 2 250 -> 1 700. lawson5 gains nothing from either (attempts
# within 2-5 % at tol 1e-9 and 1e-10), nor does lawson8 on 1 granule in 1D
# (no friction; `reject_order` alone: the same attempts at tol 1e-9, 9 % more
# at 3e-10, at 1.3-1.4x the residual): they keep the plain controller.
_REJECT_ORDER_2D = {"lawson8": 9.0, "lawson85": 9.0}


_LAWSON = {"lawson5": LawsonDopri5, "lawson8": LawsonDopri8, "lawson85": LawsonDopri85}


def _make_solver(name: str, batched: bool = False):
    """The solver and term of a solver name; `batched`: for lanes under
    `jax.vmap` (`_lanes.lane_cond` in lawson5 / lawson8)."""
    if name in _LAWSON:  # exact free flight: the term is the interaction only
        cls = _LAWSON[name]
        solver = cls(batched=True) if batched and cls is not LawsonDopri85 else cls()
        return solver, diffrax.ODETerm(lambda t, y, m: m.interaction(t, y))
    full = diffrax.ODETerm(lambda t, y, m: m.vector_field(t, y))
    classic = {"dopri5": diffrax.Dopri5, "tsit5": diffrax.Tsit5, "dopri8": diffrax.Dopri8}
    return classic[name](), full


def _controller_settings(model, solver_name):
    """The `ContactAwareController` fields a solver sets beyond the defaults:
    PI coefficients, exact free flight (Lawson solvers), and in 2D rule 4 and
    the rejection law of the 8th-order ones."""
    extra = dict(_PI_COEFFS.get(solver_name, {}))
    extra["exact_free_flight"] = solver_name in _LAWSON
    if isinstance(model.scene, Scene2D) and solver_name in _REJECT_ORDER_2D:
        extra["reject_order"] = _REJECT_ORDER_2D[solver_name]
        extra["kink_coeff"] = _kink_coeff(model)
    return extra


def _kink_coeff(model):
    """`c = alpha_n sqrt(m_eff / A)` of every candidate contact [m^(1/4) s].

    The normal force of Eq. 2 changes sign where `delta^(5/4) = c |delta'|`
    (the controller's rule 4); zero without friction, where |N| has no kink
    that matters.
    """
    m_eff, R_eff, E_eff = model.contact_constants()
    A = hertz_constant(E_eff, R_eff)
    mat = model.scene.material
    c = mat.alpha_n * jnp.sqrt(m_eff / A)
    return jnp.where(mat.mu > 0, c, 0.0)


def _make_controller(
    model, flat, tol, t0, entry_fraction, dtmin, cls=ContactAwareController, **extra
):
    """The contact-aware step controller of a model (`cls`: it or a subclass,
    `extra` its own fields): contact constants, error scales and the floors
    below which a touch counts as resting (1e-3 of the velocity scale, 1e-6
    of the length scale)."""
    m_eff, R_eff, E_eff = model.contact_constants()
    return cls(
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
