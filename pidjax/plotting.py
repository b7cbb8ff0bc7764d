"""Figures in the paper's layout (Figs. 4, 6, 8, 11) and animations of a run.

The only module using matplotlib. Figures are written headless (Agg) unless
the caller runs inside a Jupyter kernel or chose a backend with MPLBACKEND:
there the caller's backend is kept, so figures show inline.
"""

from __future__ import annotations

import base64
import io
import math
import os
import sys

import matplotlib

if "ipykernel" not in sys.modules and "MPLBACKEND" not in os.environ:
    matplotlib.use("Agg")  # files, not windows: CLI, CI and scripts run headless
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.backends.backend_agg import FigureCanvasAgg  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.patches import Circle, Rectangle  # noqa: E402

from . import _atomic  # noqa: E402
from ._analysis import wavelet_spectrum  # noqa: E402


def _savefig(fig, path, **kw) -> None:
    """`fig.savefig(path)` atomically (`pidjax._atomic`): an interrupted write
    leaves no truncated file under `path`. File objects are written directly."""
    if not isinstance(path, str | os.PathLike):
        fig.savefig(path, **kw)
        return
    fmt = os.path.splitext(os.fspath(path))[1][1:].lower()
    if not fmt:  # matplotlib's rule: the default format, its suffix appended
        fmt = matplotlib.rcParams["savefig.format"]
        path = f"{os.fspath(path)}.{fmt}"
    with _atomic.replacing(path) as tmp:
        fig.savefig(tmp, format=fmt, **kw)


def time_history(sol, *, path=None, title=None, f_max=None, wavelet_fs=500.0, dpi=150):
    """The paper's three-panel time history of one run.

    Panels: (a) normalised energies eta_PS, eta_PID, eta_sys in percent of E_in
    (Eq. 4) with the PID-less exponential decay `exp(-C t / M)` dashed;
    (b) PS velocity z' [m/s]; (c) normalised Morlet wavelet spectrum of z'
    with the frequency axis in Hz and its colour scale below.

    Args:
        sol: a `Solution`.
        path: file to write (PNG, PDF, ...); None to only return the figure.
        title: figure title.
        f_max: top of the wavelet frequency axis [Hz] (default: a quarter of
            `wavelet_fs`).
        wavelet_fs: rate [Hz] the velocity is resampled to for the wavelet
            transform (bounds its cost on long records).
        dpi: resolution of a raster `path` [dots per inch] (PDF, SVG: vector).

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
    mesh = ax.pcolormesh(ts[::step], freqs, W, shading="auto", cmap="Greys",
                         rasterized=True, vmin=0.0, vmax=1.0)  # fmt: skip
    ax.set_yscale("log")
    ax.set_ylabel("frequency [Hz]")
    ax.set_xlabel("time [s]")
    # Below the panel, so that the three time axes stay aligned.
    fig.colorbar(mesh, ax=ax, location="bottom", fraction=0.06, aspect=40,
                 label=r"wavelet magnitude of $\dot z$, $|W| / \max |W|$ [-]")  # fmt: skip
    for a, letter in zip(axes, "abc", strict=True):  # above the panel, off the data
        a.set_title(f"({letter})", loc="left", fontsize=9)
    if title:
        fig.suptitle(title)
    if path is not None:
        _savefig(fig, path, dpi=dpi)
        plt.close(fig)
    return fig


def time_bandwidth_figure(
    ds, *, path=None, variants=("ps",), title=None, linear=None, dpi=150
):
    """Bandwidth, decay time and T-B product against input energy (Figs. 3, 5, 7, 9, 10).

    Args:
        ds: a dataset from `pidjax.sweep` (dims scene, F0, member).
        path: file to write; None to only return the figure.
        variants: which measures to draw: "ps" (the PS) and/or "sys" (the
            integrated PS + PID system).
        title: figure title.
        linear: (bandwidth [rad/s], decay time [s]) of one linear reference
            drawn as horizontal lines; default both of the paper's: the
            PID-less 20 kg PS (`C/M` = 1.265 rad/s, `M/C`) and the 18.8 kg PS
            that granules which never touch a wall leave behind (`C/m_ps` =
            1.346 rad/s, `m_ps/C`; 1.2 kg of granules in every paper PID).
        dpi: resolution of a raster `path` [dots per inch] (PDF, SVG: vector).

    Returns:
        The matplotlib Figure. Error bars: the standard error of the ensemble
        mean (`<key>_se`; std / sqrt(members) for datasets without it).
    """
    C = 25.30
    if linear is None:
        references = [
            (C / 20.0, 20.0 / C, f"linear 20 kg PS (C/M = {C / 20.0:.3f} rad/s)", ":"),
            (C / 18.8, 18.8 / C, f"linear 18.8 kg PS, granules idle "
             f"(C/m = {C / 18.8:.3f} rad/s)", "--"),
        ]  # fmt: skip
    else:
        references = [(linear[0], linear[1], "linear", ":")]
    E_in = ds["E_in_mean"].mean("scene").values
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.8), constrained_layout=True)
    names = [
        ("bandwidth", r"$\Delta\omega^{**}$ [rad/s]"),
        ("decay_time", r"$\Delta\tau^{**}$ [s]"),
        ("tb", r"$\Delta\tau^{**}\Delta\omega^{**}$ [-]"),
    ]
    styles = {"ps": "-o", "sys": "--s"}
    n_members = ds.sizes.get("member", 1)
    for k_ax, (ax, (name, label)) in enumerate(zip(axes, names, strict=True)):
        for var in variants:
            key = f"{name}_{var}"
            for i in range(ds.sizes["scene"]):
                mean = ds[f"{key}_mean"].isel(scene=i).values
                if f"{key}_se" in ds:
                    err = ds[f"{key}_se"].isel(scene=i).values
                else:
                    err = ds[f"{key}_std"].isel(scene=i).values / np.sqrt(n_members)
                if not np.any(np.isfinite(mean)):
                    continue  # e.g. not decayed within the record: nothing to draw
                lab = str(ds["label"].values[i]) if "label" in ds.coords else f"scene {i}"
                if len(variants) > 1:
                    lab = f"{lab} ({'PS' if var == 'ps' else 'system'})"
                ax.errorbar(E_in, mean, yerr=err, fmt=styles[var], ms=3, lw=1, capsize=2,
                            label=lab)  # fmt: skip
        for bw, tau, ref_label, ls in references:
            ref = (bw, tau, 1.0)[k_ax]
            lab = ref_label if k_ax < 2 else ("linear (T-B = 1)" if ls == ":" else None)
            ax.axhline(ref, color="k", lw=0.8, ls=ls, label=lab)
        ax.set_xscale("log")
        ax.set_xlabel(r"input energy $E_{in}$ [J]")
        ax.set_ylabel(label)
    axes[0].legend(fontsize=7)
    if title:
        fig.suptitle(title)
    if path is not None:
        _savefig(fig, path, dpi=dpi)
        plt.close(fig)
    return fig


def frame_indices(n_samples: int, *, ts=None, t_span=None, max_frames: int = 150):
    """Sample indices shown by `animate`: every k-th sample of a window.

    Args:
        n_samples: number of samples of the record.
        ts: sample times [s] (needed only with `t_span`).
        t_span: (start, stop) [s] of the window; None for the whole record.
        max_frames: most frames; the window is subsampled by the smallest
            stride that keeps at most this many.

    Returns:
        An increasing integer numpy array, at most `max_frames` long.

    Raises:
        ValueError: `max_frames` < 1, or a window holding no sample.
    """
    if max_frames < 1:
        raise ValueError(f"max_frames must be at least 1, got {max_frames!r}")
    i0, i1 = 0, n_samples - 1
    if t_span is not None:
        t = np.asarray(ts)
        lo, hi = float(t_span[0]), float(t_span[1])
        inside = np.flatnonzero((t >= lo) & (t <= hi))
        if inside.size == 0:
            raise ValueError(
                f"t_span: no sample in [{lo}, {hi}] s (record {t[0]} to {t[-1]} s)"
            )
        i0, i1 = int(inside[0]), int(inside[-1])
    stride = max(1, math.ceil((i1 - i0 + 1) / max_frames))
    return np.arange(i0, i1 + 1, stride)


class GranuleAnimation:
    """The granules in the moving container, frame by frame (from `animate`).

    Attributes:
        figure: the matplotlib Figure (Agg canvas, not managed by pyplot).
        frame_indices: the sample index into `sol.ts` of each frame.
        times: the time of each frame [s].
        granules: the Circle patches, in granule order (centres and radii in mm).
        spokes: in 2D, one line per granule from its centre to its rim at the
            rotation angle (the integral of `sol.spins`, zero at t = 0); empty in 1D.
        container: the Rectangle of the container [mm].
        fps: frames per second of the written animation [1/s].

    In a notebook the object shows itself as the animated GIF (`_repr_html_`);
    `to_jshtml()` gives matplotlib's JavaScript player with controls instead
    (slower: it redraws the whole figure for every frame).
    """

    def __init__(self, figure, frame_indices, times, granules, container, update, fps,
                 spokes=()):  # fmt: skip
        self.figure = figure
        self.spokes = list(spokes)
        self.frame_indices = frame_indices
        self.times = times
        self.granules = granules
        self.container = container
        self.fps = fps
        self._update = update

    def __len__(self) -> int:
        return len(self.frame_indices)

    def update(self, k: int):
        """Move the artists to frame `k`; returns the changed artists."""
        return self._update(k)

    def frames(self, progress=None) -> list:
        """Every frame as a PIL image (the static background is drawn once).

        Args:
            progress: callable `(frame, n_frames)` called after each frame.
        """
        from PIL import Image

        canvas = self.figure.canvas
        moving = self._update(0)
        for a in moving:
            a.set_animated(True)
        canvas.draw()  # background: everything that does not move
        background = canvas.copy_from_bbox(self.figure.bbox)
        images = []
        try:
            for k in range(len(self)):
                canvas.restore_region(background)
                for a in self._update(k):
                    self.figure.draw_artist(a)
                rgba = np.asarray(canvas.buffer_rgba())
                images.append(Image.fromarray(rgba[..., :3].copy()))
                if progress is not None:
                    progress(k + 1, len(self))
        finally:
            for a in moving:
                a.set_animated(False)
        return images

    def gif_bytes(self, progress=None) -> bytes:
        """The animation as GIF file contents (Pillow), looping."""
        images = self.frames(progress)
        buf = io.BytesIO()
        images[0].save(
            buf, format="GIF", save_all=True, append_images=images[1:],
            duration=1000.0 / self.fps, loop=0,
        )  # fmt: skip
        return buf.getvalue()

    def _img_tag(self, data: bytes) -> str:
        b64 = base64.b64encode(data).decode("ascii")
        return f'<img src="data:image/gif;base64,{b64}" alt="pidjax animation"/>'

    def save(self, path, progress=None) -> None:
        """Write `path`: `.gif` (Pillow) or `.html` (a page holding the GIF).

        Raises:
            ValueError: another suffix.
        """
        suffix = os.path.splitext(str(path))[1].lower()
        if suffix not in (".gif", ".html"):
            raise ValueError(f"path must end in .gif or .html, got {str(path)!r}")
        data = self.gif_bytes(progress)
        if suffix == ".gif":
            _atomic.write_bytes(path, data)
        else:
            _atomic.write_text(
                path, f"<!DOCTYPE html>\n<html><body>{self._img_tag(data)}</body></html>\n"
            )

    def _repr_html_(self) -> str:
        return self._img_tag(self.gif_bytes())

    def to_jshtml(self) -> str:
        """matplotlib's JavaScript player (play, pause, step) as an HTML string."""
        from matplotlib import animation

        anim = animation.FuncAnimation(
            self.figure, self._update, frames=len(self), interval=1000.0 / self.fps,
            blit=False, cache_frame_data=False,
        )  # fmt: skip
        return anim.to_jshtml(fps=self.fps, default_mode="loop")


def animate(
    sol,
    path=None,
    *,
    t_span=None,
    max_frames: int = 150,
    fps: float = 15.0,
    dpi: float = 80.0,
    title=None,
    progress=None,
) -> GranuleAnimation:
    """Animation of the granules in the moving container, with the PS trace.

    Top: the container (its left wall at the PS displacement z(t), in 2D its
    floor at y = 0) and every granule as a circle of its true radius at its
    lab-frame centre (`sol.positions`), in millimetres, to scale. A 1D scene
    is drawn as a channel of height `2 max(radii)` with the centres on its
    mid-line. In 2D a spoke in each granule shows its rotation. Bottom: z(t)
    [mm] with a marker at the frame's time.

    Frames are every k-th sample of the window (`frame_indices`), at most
    `max_frames`, so a 10-s record animates in seconds. The PS oscillates at
    about 10 Hz: for motion the eye can follow, animate a short window
    (`t_span=(0.0, 0.5)`) rather than the whole record.

    Args:
        sol: a `Solution` (1D or 2D scene).
        path: where to write it: `.gif` (Pillow) or `.html` (a page holding
            the GIF); None writes nothing (call `.save(path)` later). In a
            notebook, the returned object as a cell's value shows the GIF.
        t_span: (start, stop) [s] of the window; None for the whole record.
        max_frames: most frames.
        fps: frames per second of the written animation [1/s].
        dpi: resolution of the frames [dots per inch]; the figure is 6.4 x 5 in.
        title: figure title.
        progress: callable `(frame, n_frames)` called while writing `path`.

    Returns:
        A `GranuleAnimation`.

    Raises:
        ValueError: an unknown file suffix, or bad `t_span` / `max_frames`.
    """
    if path is not None and os.path.splitext(str(path))[1].lower() not in (".gif", ".html"):
        raise ValueError(f"path must end in .gif or .html, got {str(path)!r}")
    scene = sol.scene
    ts = np.asarray(sol.ts)
    idx = frame_indices(ts.size, ts=ts, t_span=t_span, max_frames=max_frames)
    mm = 1e3
    z = mm * np.asarray(sol.z)
    radii = mm * np.asarray(scene.radii)
    pos = mm * np.asarray(sol.positions)
    if scene.ndim == 1:
        length = mm * float(scene.length)
        height = 2 * float(radii.max()) if radii.size else 1.0
        xy = np.stack([pos, np.full_like(pos, height / 2)], axis=-1)
    else:
        length, height = (mm * float(s) for s in np.asarray(scene.size))
        xy = pos
        spins = np.asarray(sol.spins)  # rotation angle: trapezoidal integral [rad]
        dt = np.diff(ts)[:, None]
        theta = np.concatenate(
            [
                np.zeros((1, spins.shape[1])),
                np.cumsum(0.5 * dt * (spins[1:] + spins[:-1]), 0),
            ]
        )

    fig = Figure(figsize=(6.4, 5.0), dpi=dpi, layout="constrained")
    FigureCanvasAgg(fig)
    ax, ax_z = fig.subplots(2, 1, height_ratios=(3, 1))
    zw = z[idx[0] : idx[-1] + 1]
    pad = 0.05 * max(length, height)
    ax.set_xlim(zw.min() - pad, zw.max() + length + pad)
    ax.set_ylim(-pad, height + pad)
    ax.set_aspect("equal")
    ax.set_xlabel("x [mm] (lab frame)")
    ax.set_ylabel("y [mm]")
    i = idx[0]
    container = Rectangle((z[i], 0.0), length, height, fill=False, lw=1.5, color="k")
    ax.add_patch(container)
    circles = []
    for g in range(radii.size):
        c = Circle(tuple(xy[i, g]), radii[g], color=f"C{g % 10}", alpha=0.8)
        ax.add_patch(c)
        circles.append(c)
    spokes = []
    if scene.ndim == 2:
        for _ in range(radii.size):
            (line,) = ax.plot([], [], color="k", lw=1)
            spokes.append(line)
    label = ax.set_title("t = 0.0000 s", fontsize=9)  # the frame's time

    stride = max(1, (idx[-1] - idx[0] + 1) // 2000)  # trace: at most ~2000 points
    sl = slice(idx[0], idx[-1] + 1, stride)
    ax_z.plot(ts[sl], z[sl], lw=0.7, color="0.3")
    (marker,) = ax_z.plot([ts[i]], [z[i]], "o", color="C3", ms=4)
    ax_z.set_xlabel("time [s]")
    ax_z.set_ylabel("z [mm]")
    if title:
        fig.suptitle(title)

    def update(k):
        j = idx[k]
        container.set_x(z[j])
        for g, c in enumerate(circles):
            c.set_center(tuple(xy[j, g]))
        for g, line in enumerate(spokes):
            cx, cy = xy[j, g]
            end = (cx + radii[g] * np.cos(theta[j, g]), cy + radii[g] * np.sin(theta[j, g]))
            line.set_data([cx, end[0]], [cy, end[1]])
        marker.set_data([ts[j]], [z[j]])
        label.set_text(f"t = {ts[j]:.4f} s")
        return [container, *circles, *spokes, marker, label]

    update(0)
    fig.canvas.draw()  # lay out once; the layout engine is not re-run per frame
    fig.set_layout_engine("none")
    anim = GranuleAnimation(fig, idx, ts[idx], circles, container, update, fps, spokes)
    if path is not None:
        anim.save(path, progress=progress)
    return anim


def design_history(history, *, path=None, title=None, dpi=150):
    """The record of `optimize_container`: objective, design and gradient per step.

    Panels: (a) the estimate of the smoothed objective J at each step with
    +-2 standard errors [unit of the measure], and J re-measured at the final
    design (`DesignHistory.answer`) where there is one; (b) the design
    parameters [mm] with the box bounds dashed and the final design; (c) the
    signed gradient estimate dJ/d(ln p) per parameter with +-2 standard
    errors [unit of the measure]. The top axis counts simulations (every
    chain's). A multi-chain run draws the chain it selected as above and the
    other chains' values and designs as thin grey lines.

    Args:
        history: a `DesignHistory`.
        path: file to write (PNG, PDF, ...); None to only return the figure.
        title: figure title.
        dpi: resolution of a raster `path` [dots per inch] (PDF, SVG: vector).

    Returns:
        The matplotlib Figure.
    """
    from matplotlib.ticker import MaxNLocator

    from ._labels import unit_text

    unit = unit_text(history.objective) or "unit of the measure"
    n = len(history.value)
    steps = np.arange(n)
    fig, axes = plt.subplots(3, 1, figsize=(6.4, 7.5), sharex=True, layout="constrained")
    ax = axes[0]
    v, se = np.asarray(history.value), np.asarray(history.value_se)
    others = [c for k, c in enumerate(history.chains or []) if k != history.selected]
    for c in others:
        ax.plot(steps, c["value"], "-", color="0.6", lw=0.7)
    ax.fill_between(steps, v - 2 * se, v + 2 * se, color="0.85", label="$\\pm$2 SE")
    ax.plot(steps, v, "o-", ms=3, label="J estimate at the step's design")
    ans = history.answer
    if ans is not None and ans.get("value") is not None:
        a_se = ans.get("value_se")
        a_se = np.nan if a_se is None else float(a_se)
        runs = int(ans["simulations"])
        ax.errorbar([n], [float(ans["value"])], yerr=[2 * a_se], fmt="*", ms=10,
                    color="C3", capsize=3, clip_on=False,
                    label=f"final design, {runs} fresh runs")  # fmt: skip
    ax.set_ylabel(f"smoothed {history.objective} [{unit}]")
    ax.legend(fontsize=8)
    # Simulations grow by the same count every step: a linear top axis.
    per_step = float(history.simulations[-1]) / n
    top = ax.secondary_xaxis(
        "top", functions=(lambda s: (s + 1) * per_step, lambda m: m / per_step - 1)
    )
    top.xaxis.set_major_locator(MaxNLocator(6, integer=True))
    top.set_xlabel("simulations (cumulative)")
    ax = axes[1]
    for k, name in enumerate(history.params):
        for c in others:
            ax.plot(steps, 1e3 * np.asarray(c["design"])[:, k], "-", color="0.6", lw=0.7)
        d = 1e3 * np.asarray(history.design)[:, k]
        (line,) = ax.plot(steps, d, "o-", ms=3, label=name)
        ax.plot([n], [1e3 * float(history.final[k])], "*", ms=10, color=line.get_color(),
                clip_on=False)  # fmt: skip
        for b in history.bounds[k]:
            ax.axhline(1e3 * b, color=line.get_color(), ls="--", lw=0.7)
    ax.set_yscale("log")
    ax.set_ylabel("design [mm]")
    ax.legend(fontsize=8, title="star: final design", title_fontsize=7)
    ax = axes[2]
    g, g_se = (
        np.asarray(history.grad, dtype=float),
        np.asarray(history.grad_se, dtype=float),
    )
    for k, name in enumerate(history.params):
        label = f"$\\partial J/\\partial \\ln {name}$"
        ax.errorbar(steps, g[:, k], yerr=2 * np.nan_to_num(g_se[:, k]), fmt="o-", ms=3,
                    lw=1, capsize=2, label=label)  # fmt: skip
        if ans is not None and ans.get("grad") is not None:
            a_g, a_gse = (
                np.asarray(ans[key], dtype=float)[k] for key in ("grad", "grad_se")
            )
            ax.errorbar([n], [a_g], yerr=[2 * np.nan_to_num(a_gse)], fmt="*", ms=10,
                        color="C3", capsize=3, clip_on=False)  # fmt: skip
    ax.axhline(0.0, color="k", lw=0.7)
    ax.set_ylabel(f"gradient $\\partial J/\\partial \\ln p$ [{unit}]")
    ax.ticklabel_format(axis="y", style="sci", scilimits=(-3, 4), useOffset=False)
    ax.legend(fontsize=8, title="$\\pm$2 SE", title_fontsize=7)
    ax.set_xlabel("optimizer step")
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    fig.suptitle(
        title
        or f"Optimising the smoothed {history.objective} over {', '.join(history.params)}",
        fontsize=11,
    )
    if path is not None:
        _savefig(fig, path, dpi=dpi)
    return fig
