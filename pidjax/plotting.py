"""Figures in the paper's layout (Figs. 4, 6, 8, 11); the only module using matplotlib."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")  # files, not windows: runs headless (CLI, CI, notebooks save)
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ._analysis import wavelet_spectrum  # noqa: E402


def time_history(sol, *, path=None, title=None, f_max=None, wavelet_fs=500.0):
    """The paper's three-panel time history of one run.

    Panels: (a) normalised energies eta_PS, eta_PID, eta_sys in percent of E_in
    (Eq. 4) with the PID-less exponential decay `exp(-C t / M)` dashed;
    (b) PS velocity z' [m/s]; (c) normalised Morlet wavelet spectrum of z'
    with the frequency axis in Hz.

    Args:
        sol: a `Solution`.
        path: file to write (PNG, PDF, ...); None to only return the figure.
        title: figure title.
        f_max: top of the wavelet frequency axis [Hz] (default: a quarter of
            `wavelet_fs`).
        wavelet_fs: rate [Hz] the velocity is resampled to for the wavelet
            transform (bounds its cost on long records).

    Returns:
        The matplotlib Figure.
    """
    ts = np.asarray(sol.ts)
    led = sol.ledger
    E_in = float(led.E_in[-1])
    eta_ps = 100 * np.asarray(led.E_PS) / E_in
    eta_pid = 100 * np.asarray(led.E_PID) / E_in
    M = float(sol.scene.ps.m + np.sum(np.asarray(sol.scene.masses)))
    t0 = float(sol.t0)
    linear = 100 * np.exp(-float(sol.scene.ps.C) / M * np.clip(ts - t0, 0, None))

    fig, axes = plt.subplots(3, 1, figsize=(7, 8), sharex=True, constrained_layout=True)
    ax = axes[0]
    ax.plot(ts, eta_ps, label=r"$\eta_{PS}$", lw=1)
    ax.plot(ts, eta_pid, label=r"$\eta_{PID}$", lw=1)
    ax.plot(ts, eta_ps + eta_pid, label=r"$\eta_{sys}$", lw=1)
    ax.plot(ts, linear, "k--", lw=1, label="no PID")
    ax.set_ylabel("energy [% of $E_{in}$]")
    ax.set_ylim(0, 105)
    ax.legend(loc="upper right", fontsize=8)

    axes[1].plot(ts, np.asarray(sol.z_dot), lw=0.6)
    axes[1].set_ylabel(r"$\dot z$ [m/s]")

    fs = 1.0 / (ts[1] - ts[0])
    step = max(1, int(round(fs / wavelet_fs)))
    v = np.asarray(sol.z_dot)[::step]
    fs_w = fs / step
    f_max = fs_w / 4 if f_max is None else f_max
    freqs = np.geomspace(1.0, f_max, 96)
    W = np.asarray(wavelet_spectrum(v, fs_w, freqs))
    ax = axes[2]
    ax.pcolormesh(ts[::step], freqs, W, shading="auto", cmap="Greys", rasterized=True)
    ax.set_yscale("log")
    ax.set_ylabel("frequency [Hz]")
    ax.set_xlabel("time [s]")
    for a, letter in zip(axes, "abc", strict=True):
        a.text(0.01, 0.92, f"({letter})", transform=a.transAxes, fontsize=9)
    if title:
        fig.suptitle(title)
    if path is not None:
        fig.savefig(path, dpi=110)
        plt.close(fig)
    return fig


def time_bandwidth_figure(ds, *, path=None, variants=("ps",), title=None, linear=None):
    """Bandwidth, decay time and T-B product against input energy (Figs. 3, 5, 7, 9, 10).

    Args:
        ds: a dataset from `pidjax.sweep` (dims scene, F0, member).
        path: file to write; None to only return the figure.
        variants: which measures to draw: "ps" (the PS) and/or "sys" (the
            integrated PS + PID system).
        title: figure title.
        linear: (bandwidth [rad/s], decay time [s]) of the linear reference
            drawn as horizontal lines; default the PID-less 20 kg PS, `C/M`
            and `M/C` with the scene's C and M.

    Returns:
        The matplotlib Figure. Error bars: ensemble standard deviation.
    """
    if linear is None:
        C, M = 25.30, 20.0
        linear = (C / M, M / C)
    E_in = ds["E_in_mean"].mean("scene").values
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.8), constrained_layout=True)
    names = [
        ("bandwidth", r"$\Delta\omega^{**}$ [rad/s]"),
        ("decay_time", r"$\Delta\tau^{**}$ [s]"),
        ("tb", r"$\Delta\tau^{**}\Delta\omega^{**}$ [-]"),
    ]
    refs = (linear[0], linear[1], 1.0)
    styles = {"ps": "-o", "sys": "--s"}
    for ax, (name, label), ref in zip(axes, names, refs, strict=True):
        for var in variants:
            key = f"{name}_{var}"
            for i in range(ds.sizes["scene"]):
                mean = ds[f"{key}_mean"].isel(scene=i).values
                std = ds[f"{key}_std"].isel(scene=i).values
                if not np.any(np.isfinite(mean)):
                    continue  # e.g. not decayed within the record: nothing to draw
                lab = str(ds["label"].values[i]) if "label" in ds.coords else f"scene {i}"
                if len(variants) > 1:
                    lab = f"{lab} ({'PS' if var == 'ps' else 'system'})"
                ax.errorbar(E_in, mean, yerr=std, fmt=styles[var], ms=3, lw=1, capsize=2,
                            label=lab)  # fmt: skip
        ax.axhline(ref, color="k", lw=0.8, ls=":", label="linear")
        ax.set_xscale("log")
        ax.set_xlabel(r"input energy $E_{in}$ [J]")
        ax.set_ylabel(label)
    axes[0].legend(fontsize=7)
    if title:
        fig.suptitle(title)
    if path is not None:
        fig.savefig(path, dpi=110)
        plt.close(fig)
    return fig
