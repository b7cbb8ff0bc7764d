"""`metrics`: the paper's measures of one run, as a mapping of JAX scalars.

Dissipation (Eq. 6), energy balance (Eq. 3-6), and the nonlinear bandwidth,
decay time and time-bandwidth product (Eq. 7, Sect. 3) of the PS and of the
integrated PS + PID system.
"""

from __future__ import annotations

from ._analysis import (
    decay_time,
    ps_energy_envelope,
    rms_bandwidth,
    system_envelope,
    time_bandwidth_product,
)
from ._energy import balance_residual

METRIC_KEYS = (
    "energy_residual",
    "r_pid",
    "r_ps",
    "bandwidth_ps",
    "bandwidth_sys",
    "decay_time_ps",
    "decay_time_sys",
    "tb_ps",
    "tb_sys",
    "E_in",
    "steps",
    "rejected_steps",
    "impacts",
)


def metrics(sol, *, envelope: str = "energy", decay: str = "last") -> dict:
    """The paper's measures of a run.

    Args:
        sol: a `Solution` from `simulate`.
        envelope: PS envelope for the bandwidth: "energy" (default,
            `sqrt(2 E_PS / m_ps)`, the more accurate; see `pidjax._analysis`)
            or "hilbert" (the Hilbert envelope of z', the paper's operator).
        decay: the 1/e crossing of the decay times, "last" (default) or
            "first" (`decay_time` gives both readings and why "last").

    Returns:
        A dict of JAX scalars:

        - `energy_residual`: max over samples of |E_in + E(0) - (E_PS + E_PID
          + W_PS + W_vis + W_f)| / (E_in(t_end) + E(0)) [-], E(0) the energy
          stored at t = 0 (zero from rest); see `balance_residual`.
        - `r_pid`, `r_ps`: eventual dissipation of the PID and the PS (Eq. 6) [%].
        - `bandwidth_ps`: Eq. 7 on the PS envelope [rad/s].
        - `bandwidth_sys`: Eq. 7 on `sqrt(E_PS + E_PID)`, the system envelope
          (a linear oscillator gives C/m with either) [rad/s].
        - `decay_time_ps`, `decay_time_sys`: last (or first) 1/e crossing after the peak
          of E_PS and of E_PS + E_PID, each plus `C z z'/2`, the term that
          removes the PS's damping ripple (exact `m/C` for a linear PS) [s].
        - `tb_ps`, `tb_sys`: time-bandwidth products [-].
        - `E_in`: input energy [J].
        - `steps`, `rejected_steps`, `impacts`: solver statistics.
        - `max_strain`: the largest contact strain, overlap / radius [-]
          (`SolverStats.max_strain`; Hertz theory holds below 1 %). Not in
          `METRIC_KEYS`, which lists the measures.

        `r_pid` and `r_ps` are shares of all the energy the run had, `E_in +
        E(0)`: of the input work for a scene at rest (the paper's), of the
        initial kinetic energy too for a scene given initial velocities.

    Example:
        >>> import jax; jax.config.update("jax_enable_x64", True)
        >>> import pidjax
        >>> sol = pidjax.simulate(pidjax.paper_scene(0), F0=5e3, t_end=10.0)
        >>> round(float(pidjax.metrics(sol)["bandwidth_ps"]), 3)
        1.265
    """
    if envelope not in ("energy", "hilbert"):
        raise ValueError(f"envelope must be 'energy' or 'hilbert', got {envelope!r}")
    if decay not in ("last", "first"):
        raise ValueError(f"decay must be 'last' or 'first', got {decay!r}")
    led = sol.ledger
    ts = sol.ts
    fs = 1.0 / (ts[1] - ts[0])
    E_in = led.E_in[-1]
    budget = E_in + led.E_0  # E_in from rest; a moving start brings its own energy
    E_sys = led.E_PS + led.E_PID
    if envelope == "energy":
        bw_ps = rms_bandwidth(
            ps_energy_envelope(led.E_PS, sol.scene.ps.m), fs, envelope=None
        )
    else:
        bw_ps = rms_bandwidth(sol.z_dot, fs, envelope="hilbert")
    bw_sys = rms_bandwidth(system_envelope(E_sys), fs, envelope=None)
    # The PS energy falls in steps (dE/dt = -C z'^2): its 1/e crossing can sit
    # up to the damping ratio (1 %) from m/C. V = E_PS + C z z'/2 differs from
    # E_PS by that ratio but decays exactly as exp(-C t/m) in free motion
    # (dV/dt = -(C/m) V), so its crossing is exact for the linear case.
    ripple = 0.5 * sol.scene.ps.C * sol.z * sol.z_dot
    tau_ps = decay_time(led.E_PS + ripple, ts, decay=decay)
    tau_sys = decay_time(E_sys + ripple, ts, decay=decay)
    return {
        "energy_residual": balance_residual(led),
        "r_pid": 100.0 * led.W_PID[-1] / budget,
        "r_ps": 100.0 * led.W_PS[-1] / budget,
        "bandwidth_ps": bw_ps,
        "bandwidth_sys": bw_sys,
        "decay_time_ps": tau_ps,
        "decay_time_sys": tau_sys,
        "tb_ps": time_bandwidth_product(bw_ps, tau_ps),
        "tb_sys": time_bandwidth_product(bw_sys, tau_sys),
        "E_in": E_in,
        "steps": sol.stats.steps,
        "rejected_steps": sol.stats.rejected_steps,
        "impacts": sol.stats.impacts,
        "max_strain": sol.stats.max_strain,
    }
