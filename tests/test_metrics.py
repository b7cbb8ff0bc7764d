"""`metrics` on runs with closed-form answers (docs/paper_reading.md#linear-references).

Linear references: the PID-less PS of 20 kg has bandwidth C/m = 1.265 rad/s,
decay time m/C = 0.7905 s, product 1; a PID whose granule never touches a wall
leaves the 18.8 kg PS alone: 1.346 rad/s, 0.743 s, 1.
"""

import numpy as np
import pytest

import pidjax

C = 25.30


@pytest.fixture(scope="module")
def linear_runs():
    pid_less = pidjax.simulate(pidjax.paper_scene(0), F0=5e3, t_end=10.0)
    no_impact = pidjax.simulate(pidjax.paper_scene(1, 1), F0=100.0, t_end=10.0)
    return {20.0: pid_less, 18.8: no_impact}


@pytest.mark.parametrize("m", [20.0, 18.8])
def test_linear_bandwidth_decay_and_product(linear_runs, m):
    sol = linear_runs[m]
    assert int(sol.stats.impacts) == 0
    mt = pidjax.metrics(sol)
    for key in ("bandwidth_ps", "bandwidth_sys"):
        assert float(mt[key]) == pytest.approx(C / m, rel=1e-3), key
    for key in ("decay_time_ps", "decay_time_sys"):
        assert float(mt[key]) == pytest.approx(m / C, rel=1e-3), key
    for key in ("tb_ps", "tb_sys"):
        assert float(mt[key]) == pytest.approx(1.0, rel=1e-3), key
    assert float(mt["r_ps"]) == pytest.approx(100.0, abs=1e-2)  # decayed by 10 s
    assert float(mt["r_pid"]) == 0.0


def test_hilbert_envelope_option_is_close_on_linear_case(linear_runs):
    sol = linear_runs[20.0]
    bw = float(pidjax.metrics(sol, envelope="hilbert")["bandwidth_ps"])
    # The Hilbert envelope's onset overshoot biases it by ~0.15 % with the
    # 1 ms shock (pidjax._analysis docstring): honest bound, not the 0.1 %.
    assert bw == pytest.approx(C / 20.0, rel=3e-3)


def test_metrics_rejects_unknown_envelope(linear_runs):
    with pytest.raises(ValueError, match="envelope"):
        pidjax.metrics(linear_runs[20.0], envelope="magic")


def test_impacts_change_the_measures_and_keep_the_balance():
    sol = pidjax.simulate(pidjax.paper_scene(1, 1), F0=5e3, t_end=10.0)
    mt = pidjax.metrics(sol)
    assert int(mt["impacts"]) > 50
    assert float(mt["energy_residual"]) < 1e-6
    # Eventual dissipation (Eq. 6) plus the energy still stored at t_end
    # accounts for all of the input energy, to the balance residual; and by
    # 10 s almost nothing is left (how little depends on the chaotic impact
    # sequence: 0.013 % in one trajectory, so bound it loosely).
    led = sol.ledger
    stored = 100.0 * float((led.E_PS[-1] + led.E_PID[-1]) / led.E_in[-1])
    total = float(mt["r_pid"] + mt["r_ps"])
    assert total + stored == pytest.approx(100.0, abs=1e-5)
    assert 0 <= stored < 0.1
    assert 0 < float(mt["r_pid"]) < 100
    # Not the linear case any more.
    assert abs(float(mt["decay_time_ps"]) - 18.8 / C) > 1e-3


def test_horizon_and_sampling_convergence_of_bandwidth():
    """Doubling the horizon or the sampling rate moves the bandwidth < 0.2 %.

    Horizon doubling keeps the trajectory (same steps up to 10 s) and only
    changes the record's truncation; the sampling check decimates one run.
    """
    scene = pidjax.paper_scene(1, 1)
    long = pidjax.simulate(scene, F0=5e3, t_end=20.0, fs=2000.0)
    n10 = 20001
    ref = float(pidjax.metrics(long)["bandwidth_ps"])
    fs_ = 2000.0
    E = np.asarray(long.ledger.E_PS[:n10])
    bw10 = float(pidjax.rms_bandwidth(np.sqrt(2 * E / 18.8), fs_, envelope=None))
    bw10_half = float(
        pidjax.rms_bandwidth(np.sqrt(2 * E[::2] / 18.8), fs_ / 2, envelope=None)
    )
    assert bw10 == pytest.approx(ref, rel=2e-3)
    assert bw10_half == pytest.approx(bw10, rel=2e-3)
