"""Convergence of the measures in horizon and sampling rate.

One run of 1 granule, Config 1, F0 = 5 kN over 20 s sampled at 8 kHz; the
records of shorter horizons and lower rates are its truncations and
decimations (the save grid does not change the steps, so the trajectory is
the same). Prints a markdown table of bandwidth_ps and decay_time_ps, and their
change relative to the default (10 s, 2 kHz).

    python studies/convergence.py [--smoke]
"""

import argparse

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

import pidjax  # noqa: E402


def measures(sol, n, step):
    led = sol.ledger
    ts = np.asarray(sol.ts[:n:step])
    E_ps = np.asarray(led.E_PS[:n:step])
    z, zd = np.asarray(sol.z[:n:step]), np.asarray(sol.z_dot[:n:step])
    m, C = float(sol.scene.ps.m), float(sol.scene.ps.C)
    fs = 1.0 / (ts[1] - ts[0])
    bw = float(pidjax.rms_bandwidth(np.sqrt(2 * E_ps / m), fs, envelope=None))
    tau = float(pidjax.decay_time(E_ps + 0.5 * C * z * zd, ts))
    return bw, tau


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--smoke", action="store_true")
    args = ap.parse_args()
    t_max, fs_max = (4.0, 2000.0) if args.smoke else (20.0, 8000.0)
    horizons = [2.0, 4.0] if args.smoke else [5.0, 10.0, 20.0]
    rates = (
        [500.0, 1000.0, 2000.0] if args.smoke else [500.0, 1000.0, 2000.0, 4000.0, 8000.0]
    )
    default = (horizons[-1], rates[-1]) if args.smoke else (10.0, 2000.0)
    sol = pidjax.simulate(pidjax.paper_scene(1, 1), F0=5e3, t_end=t_max, fs=fs_max)
    table = {}
    for T in horizons:
        for fs in rates:
            step = int(round(fs_max / fs))
            n = int(round(T * fs_max)) + 1
            table[T, fs] = measures(sol, n, step)
    ref_bw, ref_tau = table[default]
    head = f"1 granule, Config 1, F0 = 5 kN; change against {default[0]:g} s"
    print(f"{head}, {default[1]:g} Hz")
    print(
        "| horizon [s] | fs [Hz] | bandwidth_ps [rad/s] | change | decay_time_ps [s] |",
        end="",
    )
    print(" change |")
    print("| --- | --- | --- | --- | --- | --- |")
    for (T, fs), (bw, tau) in table.items():
        print(
            f"| {T:g} | {fs:g} | {bw:.5f} | {bw / ref_bw - 1:+.2e} | {tau:.5f} "
            f"| {tau / ref_tau - 1:+.2e} |"
        )


if __name__ == "__main__":
    main()
