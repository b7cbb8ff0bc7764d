"""Units, names and titles shared by datasets, the command line and figures.

One table says what each measure is and in which unit, so that a sweep's
netCDF attributes, the CLI's printed tables and the figures' axis labels say
the same thing.
"""

from __future__ import annotations

import sys

# (units, long_name) of every per-lane quantity of `run_lanes` / `sweep`.
# Units follow UDUNITS spelling as the CF conventions ask ("1": dimensionless).
MEASURES = {
    "energy_residual": (
        "1",
        "largest energy-balance residual over the record, relative to the input energy",
    ),
    "r_pid": ("%", "input energy dissipated by the PID (contact damping, friction), Eq. 6"),
    "r_ps": ("%", "input energy dissipated by the PS damping, Eq. 6"),
    "bandwidth_ps": ("rad/s", "nonlinear RMS bandwidth of the PS, Eq. 7"),
    "bandwidth_sys": ("rad/s", "nonlinear RMS bandwidth of the PS + PID system, Eq. 7"),
    "decay_time_ps": ("s", "decay time of the PS energy envelope to 1/e, Eq. 7"),
    "decay_time_sys": ("s", "decay time of the PS + PID energy envelope to 1/e, Eq. 7"),
    "tb_ps": ("1", "time-bandwidth product of the PS"),
    "tb_sys": ("1", "time-bandwidth product of the PS + PID system"),
    "E_in": ("J", "input energy of the shock"),
    "steps": ("1", "accepted solver steps"),
    "rejected_steps": ("1", "rejected solver steps"),
    "impacts": ("1", "contact onsets (impacts)"),
    "result": ("1", "diffrax result code of the solve"),
    "max_overlap": ("m", "largest contact overlap at a step end"),
    "max_impact_speed": ("m/s", "largest closing speed at a contact onset"),
    "max_strain": ("1", "largest contact strain, overlap over the smallest granule radius"),
    "n_members": ("1", "ensemble members that count (successful, finite)"),
    "ok": ("1", "the lane's solve succeeded (result code 0)"),
    "F0_lane": ("N", "shock amplitude of the lane (F0 with the member's perturbation)"),
}

# Ensemble statistics `<measure><suffix>`: (long_name prefix, cell_methods).
STATISTICS = {
    "_mean": ("ensemble mean of the", "member: mean"),
    "_std": ("ensemble standard deviation of the", "member: standard_deviation"),
    "_se": ("standard error of the ensemble mean of the", None),
}


def units_of(name: str) -> str:
    """The unit of a measure or of one of its ensemble statistics ("" if unknown)."""
    for suffix in STATISTICS:
        if name.endswith(suffix) and name[: -len(suffix)] in MEASURES:
            name = name[: -len(suffix)]
    return MEASURES.get(name, ("", ""))[0]


def unit_text(name: str) -> str:
    """The unit as written in tables and axis labels: "%", "rad/s", "-" (dimensionless)."""
    unit = units_of(name)
    return "-" if unit == "1" else unit


def force_text(F0: float) -> str:
    """A force in words: 100 N, 2.5 kN, 10 kN."""
    F0 = float(F0)
    return f"{F0 / 1e3:g} kN" if abs(F0) >= 1e3 else f"{F0:g} N"


def scene_title(n_granules: int, config=None, F0=None) -> str:
    """A figure title in words, e.g. "3 granules, Config 1, F0 = 5 kN".

    Args:
        n_granules: granule count (0: the PS without a PID).
        config: the paper's initial topology, or None to leave it out.
        F0: shock amplitude [N], or None to leave it out.
    """
    n = int(n_granules)
    parts = ["no PID" if n == 0 else f"{n} granule{'' if n == 1 else 's'}"]
    if config is not None and n > 0:
        parts.append(f"Config {config}")
    if F0 is not None:
        parts.append(f"F0 = {force_text(F0)}")
    return ", ".join(parts)


def want_progress(progress) -> bool:
    """Whether to show progress: `progress` if True / False; None: on a terminal only.

    Progress goes to stderr; in logs, pipes and notebook outputs (not a
    terminal) it would only add lines, so by default it shows on a terminal.
    """
    if progress is None:
        return bool(getattr(sys.stderr, "isatty", lambda: False)())
    return bool(progress)
