"""PNG plots of a run, after figures 3–8 of Craig, Hsu & Sastry (1986).

Uses ``matplotlib.figure.Figure`` on an Agg canvas directly: no pyplot (its import and global
figure registry buy nothing when nothing is shown), so ``write_plots`` is safe to call
repeatedly and from worker processes. This module is imported only when a run is plotted,
by ``canarm run``'s plotting process (`canarm.run.plotter`): matplotlib's import is ~0.3 s.

Cost, measured (issue 10): a fresh figure creates its axes' tick objects on its first draw, a
third of a single-panel PNG, so figures 3–8, which share one size and layout, are drawn on
one reused figure and axes (`_Single`), emptied between PNGs. A long series is decimated to
a min/max pair per half pixel column of its axes (`_points`), at the samples' own times:
every column's extremes, spikes included, are drawn, for ~2500 points instead of 30 000.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Sequence

import numpy as np
from matplotlib import rc_context
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.ticker import NullLocator

from ..png import png_bytes

if TYPE_CHECKING:  # annotations only: plotting needs no bus or controller imports
    from .records import RunResult

DPI = 100  # 750 x 420 px for a single panel: the axes' text at its 8–10 pt, legible
MAX_POINTS = 5000  # per plotted line, where no axes width is given

#: Paper figure number and file name of each parameter estimate plot.
PARAMETER_FIGURES = {"m1": (3, "fig3_m1.png"), "m2": (4, "fig4_m2.png"),
                     "k1": (5, "fig5_k1.png"), "k2": (6, "fig6_k2.png")}
#: Paper figure number and file name of each joint's servo error plot (joint index from 0).
ERROR_FIGURES = {0: (7, "fig7_e1.png"), 1: (8, "fig8_e2.png")}

_EST = dict(color="C0", lw=1.2)
_TRUE = dict(color="k", lw=1.0, ls="--")
_SINGLE = dict(left=0.135, right=0.97, top=0.87, bottom=0.11)
_ADAPT = "C0"
_BASE = "C3"


def unit(name: str) -> str:
    """Unit of a parameter from its name: the two-link model's (m: mass, k: Coulomb, v: viscous)
    or a URDF arm's (``body.m``, ``body.hx``, ``body.Ixx``, ``joint.coulomb``, ``joint.viscous``)."""
    if "." in name:
        suffix = name.rsplit(".", 1)[1]
        return {"m": "kg", "coulomb": "N·m", "viscous": "N·m·s/rad"}.get(
            suffix, "kg·m" if suffix.startswith("h") else "kg·m²" if suffix.startswith("I") else "")
    return {"m": "kg", "k": "N·m", "v": "N·m·s/rad"}.get(name[:1], "")


def columns(ax: Axes) -> int:
    """The axes' width in pixel columns at the PNG's resolution: the most buckets a
    decimated line can show (figure size and margins are fixed, so this is known before drawing)."""
    return max(1, int(ax.bbox.width))


def _points(ax: Axes) -> int:
    """Points for a decimated line on ``ax``: a min and a max for each half pixel column, so no
    bucket spans more than one column. Against the whole series drawn on the same axes (a noisy
    30 000-sample walk with a one-sample spike), 0.5 % of the axes' pixels differ by more than
    an eighth of full scale, all of them antialiasing of strokes narrower than a pixel (one
    bucket a column: 0.8 %; 5000 points: 0.3 %)."""
    return 4 * columns(ax)


def decimate(t: np.ndarray, y: np.ndarray, max_points: int = MAX_POINTS) -> tuple[np.ndarray, np.ndarray]:
    """At most ``max_points`` of the series' own samples: per bucket its min and its max, at
    their own times and in time order, so a one-cycle spike is still drawn; short series are
    returned as they are. With ``_points(ax)`` points a bucket is half a pixel column: the line
    goes through every column's extremes, so it lights the pixels the whole series would, but
    for antialiasing."""
    n = len(t)
    if n <= max_points:
        return t, y
    size = -(-n // (max_points // 2))  # ceil
    k = -(-n // size)
    # pad with the last sample: argmin/argmax take the first of equal values, so never a pad
    padded = np.concatenate([y, np.full(k * size - n, y[-1])]).reshape(k, size)
    base = np.arange(k) * size
    idx = np.sort(np.column_stack([base + padded.argmin(axis=1), base + padded.argmax(axis=1)]), axis=1).ravel()
    return t[idx], y[idx]


def peaks(t: np.ndarray, y: np.ndarray, max_points: int = MAX_POINTS) -> tuple[np.ndarray, np.ndarray]:
    """Upper envelope, at most ``max_points`` buckets: for |e| on a log scale, where the
    minima of a min/max envelope (zero crossings) would fill the panel."""
    n = len(t)
    if n <= max_points:
        return t, y
    starts = np.arange(0, n, -(-n // max_points))
    return t[starts], np.maximum.reduceat(y, starts)


def steps(t: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The change points of a piecewise-constant series, for ``ax.step(where="post")``: exact
    at any length, and a handful of points."""
    i = np.flatnonzero(np.diff(v) != 0) + 1
    return np.concatenate([t[:1], t[i], t[-1:]]), np.concatenate([v[:1], v[i], v[-1:]])


def tail_rms(result: RunResult) -> tuple[np.ndarray, float]:
    """RMS servo error per joint over the last ``output.tail_s`` seconds (as in report.json),
    and the seconds that covers (less when the run is shorter)."""
    e = result.error_rad
    tail_s = result.setup.scenario.output.tail_s
    n_tail = min(len(e), max(1, int(round(tail_s / result.setup.period_s))))
    return np.sqrt(np.mean(e[-n_tail:] ** 2, axis=0)), n_tail * result.setup.period_s


def _subtitle(result: RunResult) -> str:
    mode = "adaptive" if result.adaptive else "non-adaptive"
    status = "" if result.status == "completed" else f", {result.status} at t = {result.t_s[-1]:.3f} s"
    return f"scenario {result.setup.scenario.name!r}, {mode}{status}"


def _duration(result: RunResult) -> float:
    """Simulated time covered by the records (the last cycle's period included)."""
    return len(result.t_s) * result.setup.period_s


def _figure(w: float, h: float, **margins: float) -> Figure:
    """A figure on its own Agg canvas. Margins are fixed (``subplots_adjust``), not a layout
    engine: constrained layout would cost ~0.1 s a figure, most of the plotting time."""
    fig = Figure(figsize=(w, h), dpi=DPI)
    FigureCanvasAgg(fig)
    fig.subplots_adjust(**margins)
    return fig


def _write_png(fig: Figure, path: Path) -> Path:
    """Draw ``fig`` on its canvas (at the figure's own dpi, as savefig(dpi=DPI) would) and write
    the pixels with `png_bytes`.

    Glyphs are drawn unhinted: the fonts' TrueType hinting programs were a tenth of the plotting
    instructions, and at 8–11 pt on a 100 dpi PNG the text looks the same without them."""
    with rc_context({"text.hinting": "no_hinting"}):
        fig.canvas.draw()
    path.write_bytes(png_bytes(np.asarray(fig.canvas.buffer_rgba())))
    return path


def _save(fig: Figure, path: Path) -> Path:
    _write_png(fig, path)
    fig.clear()  # no pyplot registry to close it from; drop the artists now
    return path


class _Single:
    """One 7.5 x 4.2 in figure with one axes, reused for every single-panel PNG (figures 3–8).

    The axes keeps its spines and tick objects from PNG to PNG; `save` writes the PNG and then
    removes what was drawn, and turns autoscaling back on, so the next PNG is drawn as on a
    fresh axes (tests/test_plots.py compares the pixels)."""

    def __init__(self) -> None:
        self.fig = _figure(7.5, 4.2, **_SINGLE)
        self.ax = self.fig.add_subplot()

    def save(self, path: Path) -> Path:
        _write_png(self.fig, path)
        ax = self.ax
        for artist in [*ax.lines, *ax.patches, *ax.texts, *ax.collections]:
            artist.remove()
        for inset in list(ax.child_axes):  # figures 7–8's tail inset
            inset.remove()
        if ax.legend_ is not None:
            ax.legend_.remove()
        ax.set(title="", xlabel="", ylabel="")
        ax.relim()  # the data limits of nothing: the next lines set them afresh
        ax.set_autoscale_on(True)
        return path

    def close(self) -> None:
        self.fig.clear()


def _events(ax: Axes, result: RunResult, text: bool = True) -> None:
    """Mark plant events (e.g. a payload step) with a dotted vertical line, and what changed."""
    for ev in result.plant_events:
        ax.axvline(ev["t_s"], color="0.4", ls=":", lw=1.0)
        if text:
            v = ev["value"]
            shown = f"{v:g}" if isinstance(v, (int, float)) else "none" if v is None else f"{v.mass_kg:g} kg"
            ax.text(ev["t_s"], 0.02, f" {ev['parameter']} → {shown}", transform=ax.get_xaxis_transform(),
                    ha="left", va="bottom", fontsize=8, color="0.3")


#: How far beyond the estimate's and the true value's range an estimate panel reaches, as a
#: share of that range: a bound inside it is drawn where it is, one outside it is named at the edge.
ESTIMATE_MARGIN = 0.15


OUTSIDE = "outside the bounds [l, h]"
RESET = "reset at l − δ, h + δ"


def _estimate_handles(ax: Axes) -> list:
    """The legend handles of an estimate panel, in the order estimate, true, bounds, reset."""
    handles, labels = ax.get_legend_handles_labels()
    order = [next(i for i, x in enumerate(labels) if x.startswith(p)) for p in ("estimate", "true", OUTSIDE, RESET)]
    return [handles[i] for i in order]


def estimate_limits(est: np.ndarray, true: np.ndarray) -> tuple[float, float]:
    """The y-range of an estimate panel: the estimate and the true value, with a margin, the
    same rule on every panel (a bound far from both does not flatten the curve)."""
    lo = float(min(np.min(est), np.min(true)))
    hi = float(max(np.max(est), np.max(true)))
    span = max(hi - lo, 0.1 * max(abs(lo), abs(hi)), 1e-6)
    return lo - ESTIMATE_MARGIN * span, hi + ESTIMATE_MARGIN * span


def _shade_clamped(ax: Axes, result: RunResult, j: int | None = None) -> None:
    """Shade the cycles whose torque a limit clamped: joint ``j``'s, or any joint's (None);
    one artist however many stretches (report.json ``saturation`` has the counts)."""
    c = result.clamped
    if c.size == 0 or len(c) != len(result.t_s):
        return
    mask = (c[:, j] != 0) if j is not None else (c != 0).any(axis=1)
    if not mask.any():
        return
    ax.fill_between(result.t_s, 0.0, 1.0, where=mask, step="post", transform=ax.get_xaxis_transform(),
                    color="C1", alpha=0.18, lw=0, label="torque clamped" if j is not None else "a joint's torque clamped")


def _estimate(ax: Axes, result: RunResult, j: int) -> None:
    """Estimate of parameter ``j`` against its true value, with its known bounds [l, h] (outside
    shaded) and the reset thresholds l − δ, h + δ (dashed): the same elements on every estimate
    panel.  A bound beyond the panel's range (`estimate_limits`) is named at that edge."""
    name = result.setup.names[j]
    t = result.t_s
    est, true = result.estimates[:, j], result.true_parameters[:, j]
    ax.plot(*decimate(t, est, _points(ax)), label=f"estimate of {name}", **_EST)
    ax.step(*steps(t, true), where="post", label=f"true {name}", **_TRUE)
    y0, y1 = estimate_limits(est, true)
    d = result.setup.scenario.controller.delta
    lo, hi = float(result.setup.low[j]), float(result.setup.high[j])
    for bound, side in ((lo, -1), (hi, 1)):
        if not np.isfinite(bound):
            continue
        far = bound + side * 1e3 * (abs(y1 - y0) + abs(bound) + 1.0)  # "infinitely" beyond; ylim is set below
        ax.axhspan(*sorted((bound, far)), color="C3", alpha=0.1, lw=0)
        ax.axhline(bound, color="C3", lw=0.8)
        ax.axhline(bound + side * d, color="C3", ls="--", lw=0.8)
        if not y0 <= bound <= y1:
            ax.text(0.995, 0.98 if side > 0 else 0.02, f"{'h' if side > 0 else 'l'} = {bound:g} "
                    f"{'above' if side > 0 else 'below'}", transform=ax.transAxes, ha="right",
                    va="top" if side > 0 else "bottom", fontsize=8, color="C3")
    ax.fill_between([], [], color="C3", alpha=0.1, lw=0, label=OUTSIDE)
    ax.plot([], [], color="C3", ls="--", lw=0.8, label=f"{RESET} (δ = {d:g})")
    ax.set_ylim(y0, y1)
    _events(ax, result, text=False)
    _shade_clamped(ax, result)
    ax.set_xlabel("t (s)")
    ax.set_ylabel(f"{name} ({unit(name)})")
    ax.set_xlim(0.0, _duration(result))
    ax.grid(True, alpha=0.3)


def write_plots(out_dir: Path, result: RunResult, baseline: RunResult | None = None) -> list[Path]:
    """Write the PNGs of ``result`` (and of its comparison with ``baseline``) into ``out_dir``;
    return their paths. A run of fewer than two cycles has nothing to plot: ``[]``."""
    out_dir = Path(out_dir)
    if len(result.t_s) < 2:
        return []
    names: Sequence[str] = result.setup.names
    n = result.error_rad.shape[1]
    sub = _subtitle(result)
    paths: list[Path] = []

    # Figures 3–6: one estimate each, against the true value. Titles are placed at a fixed
    # y=1.0 throughout: automatic placement measures every tick label, ~0.03 s an axes.
    single = _Single()
    for name, (num, fname) in PARAMETER_FIGURES.items():
        if name in names:
            paths.append(single.save(_parameter_figure(single.ax, out_dir / fname, result, name, num, sub)))

    # Figures 7–8: servo error of each joint.
    for j, (num, fname) in ERROR_FIGURES.items():
        if j < n:
            paths.append(single.save(_error_figure(single.ax, out_dir / fname, result, j, num, sub)))
    single.close()

    # All estimates in a grid, with bounds and reset thresholds (a URDF arm: one grid per group).
    groups = getattr(result.setup.model, "groups", None)
    if groups:
        for g in groups:
            paths.append(_save(estimates_figure(result, range(g.start, g.stop),
                                                f"{g.name}: estimates vs true values — {sub}"),
                               out_dir / f"estimates_{g.name.replace(':', '_')}.png"))
    else:
        paths.append(_save(estimates_figure(result, range(len(names)), f"Parameter estimates vs true values — {sub}"),
                           out_dir / "estimates.png"))

    # Every joint's servo error, the whole run and its last tail_s.
    paths.append(_save(servo_error_figure(result), out_dir / "servo_error.png"))

    if baseline is not None and len(baseline.t_s) >= 2:
        paths.append(_comparison(out_dir / "baseline_comparison.png", result, baseline))
    return paths


def _parameter_figure(ax: Axes, path: Path, result: RunResult, name: str, num: int, sub: str) -> Path:
    """Figures 3–6 on ``ax``: one estimate against its true value, with its bounds."""
    j = result.setup.names.index(name)
    _estimate(ax, result, j)
    d = result.setup.scenario.controller.delta
    ax.legend(_estimate_handles(ax), ["estimate", "true value", OUTSIDE, f"{RESET} (δ = {d:g})"],
              loc="best", fontsize=8)
    lo, hi = result.setup.low[j], result.setup.high[j]
    ax.set_title(f"Figure {num} — estimate of {name} ({unit(name)}),  bounds [{lo:g}, {hi:g}]\n{sub}",
                 fontsize=10, y=1.0)
    return path


def _error_figure(ax: Axes, path: Path, result: RunResult, j: int, num: int, sub: str) -> Path:
    """Figures 7–8 on ``ax``: the servo error of joint ``j``, with its last ``tail_s`` inset."""
    _error_axes(ax, result, j)
    _tail_axes(ax.inset_axes(INSET), result, j, inset=True)
    ax.set_xlabel("t (s)")
    ax.set_title(f"Figure {num} — servo error e{j + 1} (mrad)\n{sub}", fontsize=10, y=1.0)
    return path


def estimates_figure(result: RunResult, indices: Sequence[int], title: str) -> Figure:
    """Estimates ``indices`` in a two-column grid, each panel with its true value, its bounds
    and reset thresholds (`_estimate`)."""
    names = result.setup.names
    c = result.setup.scenario.controller
    idx = list(indices)
    r = len(idx)
    cols = 2 if r > 1 else 1
    rows = -(-r // cols)
    h = 2.5 * rows + 1.2
    fig = _figure(11, h, left=0.07, right=0.98, top=1 - 0.65 / h, bottom=0.75 / h, hspace=0.3, wspace=0.2)
    axes = fig.subplots(rows, cols, sharex=True, squeeze=False).ravel()
    for k, j in enumerate(idx):
        _estimate(axes[k], result, j)
        lo, hi = result.setup.low[j], result.setup.high[j]
        axes[k].set_title(f"{names[j]} ({unit(names[j])}),  bounds [{lo:g}, {hi:g}]", fontsize=10, y=1.0)
        if k < r - cols:
            axes[k].set_xlabel("")
    for ax in axes[r:]:
        ax.set_visible(False)
    handles = _estimate_handles(axes[0])
    labels = ["estimate", "true value", "outside the bounds [l, h]", f"reset thresholds l − δ, h + δ (δ = {c.delta:g})"]
    fig.legend(handles, labels, loc="lower center", ncol=4, frameon=False)
    fig.suptitle(title, fontsize=11)
    return fig


#: The servo error in the unit the terminal and report.md give it.
MRAD = 1e3
#: Where figures 7–8 put their last-``tail_s`` inset (axes fraction: x, y, width, height).
INSET = (0.62, 0.56, 0.36, 0.36)


def servo_error_figure(result: RunResult) -> Figure:
    """Every joint's servo error in mrad: the whole run (the last ``tail_s`` shaded) beside that
    last ``tail_s`` on its own scale, where the steady state the summary's RMS measures shows."""
    n = result.error_rad.shape[1]
    h = 2.4 * n + 0.9
    fig = _figure(11, h, left=0.08, right=0.98, top=1 - 0.45 / h, bottom=0.5 / h, hspace=0.32, wspace=0.18)
    grid = fig.add_gridspec(n, 2, width_ratios=(2.6, 1.0))
    for j in range(n):
        ax = fig.add_subplot(grid[j, 0], sharex=fig.axes[0] if j else None)
        _error_axes(ax, result, j)
        _tail_axes(fig.add_subplot(grid[j, 1]), result, j)
        if j < n - 1:
            ax.tick_params(labelbottom=False)
    fig.axes[-2].set_xlabel("t (s)")
    fig.axes[-1].set_xlabel("t (s)")
    fig.suptitle(f"Servo error — {_subtitle(result)}", fontsize=11)
    return fig


def _error_axes(ax: Axes, result: RunResult, j: int) -> None:
    """Servo error of joint ``j`` (mrad) with its tail RMS in the legend, as the summary gives
    it, and the tail window shaded."""
    rms, tail_s = tail_rms(result)
    end = _duration(result)
    ax.plot(*decimate(result.t_s, result.error_rad[:, j] * MRAD, _points(ax)), color=_ADAPT, lw=1.0,
            label=f"e{j + 1}  (RMS last {tail_s:g} s: {rms[j] * MRAD:.4f} mrad)")
    ax.axhline(0.0, color="k", lw=0.6, zorder=0)
    ax.axvspan(end - tail_s, end, color="0.5", alpha=0.12, lw=0)
    _events(ax, result)
    _shade_clamped(ax, result, j)
    ax.set(ylabel=f"e{j + 1} (mrad)", xlim=(0.0, end))
    ax.grid(True, alpha=0.3)
    ax.legend(loc="lower right", fontsize=8)


def _tail_axes(ax: Axes, result: RunResult, j: int, inset: bool = False) -> None:
    """The last ``tail_s`` of joint ``j``'s servo error (mrad) on a scale of its own, its RMS
    as a band of ± RMS."""
    rms, tail_s = tail_rms(result)
    end = _duration(result)
    k = max(1, int(round(tail_s / result.setup.period_s)))
    t, e = result.t_s[-k:], result.error_rad[-k:, j] * MRAD
    ax.plot(*decimate(t, e, _points(ax)), color=_ADAPT, lw=0.8)
    r = float(rms[j] * MRAD)
    ax.axhspan(-r, r, color=_ADAPT, alpha=0.12, lw=0)
    ax.axhline(0.0, color="k", lw=0.6, zorder=0)
    peak = float(np.max(np.abs(e))) if e.size else 0.0
    ax.set_ylim(-1.1 * peak if peak > 0 else -1.0, 1.1 * peak if peak > 0 else 1.0)
    ax.set_xlim(end - tail_s, end)
    ax.grid(True, alpha=0.3)
    if inset:
        ax.tick_params(labelsize=7)
        ax.set_title(f"last {tail_s:g} s (mrad), ± RMS", fontsize=8, y=1.0)
    else:
        ax.set_ylabel(f"e{j + 1} (mrad)")
        ax.set_title(f"last {tail_s:g} s: RMS {r:.4f} mrad (band ± RMS)", fontsize=9, y=1.0)


def moving_rms(e: np.ndarray, window: int) -> np.ndarray:
    """RMS of ``e`` over a centred window of ``window`` samples (shorter at the ends)."""
    n = len(e)
    c = np.concatenate([[0.0], np.cumsum(e * e)])
    start = np.arange(n) - window // 2
    a, b = np.clip(start, 0, n), np.clip(start + window, 0, n)
    return np.sqrt(np.maximum(c[b] - c[a], 0.0) / np.maximum(b - a, 1))


def _comparison(path: Path, result: RunResult, baseline: RunResult) -> Path:
    return _save(comparison_figure(result, baseline), path)


def comparison_figure(result: RunResult, baseline: RunResult) -> Figure:
    """Adaptive vs non-adaptive servo error per joint (mrad): linear on top; below, on a log
    scale, |e| (faint) and its RMS over a centred window (bold), so a 100x gap reads at a glance."""
    n = result.error_rad.shape[1]
    tail_s = tail_rms(result)[1]
    window_s = min(0.5, _duration(result) / 20)  # RMS window of the log panel
    t_end = max(_duration(result), _duration(baseline))
    runs = [(baseline, "non-adaptive", _BASE), (result, "adaptive", _ADAPT)]  # adaptive drawn on top
    fig = _figure(6.5 * n, 7.5, left=0.08, right=0.98, top=0.85, bottom=0.07, hspace=0.08, wspace=0.2)
    axes = fig.subplots(2, n, sharex=True, squeeze=False)
    for j in range(n):
        lin, log = axes[0, j], axes[1, j]
        floor = np.inf  # lowest windowed RMS: the log axis need not go much below it
        for run, label, color in runs:
            t, e = run.t_s, run.error_rad[:, j]
            rms, run_tail_s = tail_rms(run)
            e = e * MRAD
            lin.plot(*decimate(t, e, _points(lin)), color=color, lw=1.0,
                     label=f"{label}: RMS last {run_tail_s:g} s = {rms[j] * MRAD:.4f} mrad")
            log.plot(*peaks(t, np.abs(e), columns(log)), color=color, lw=0.6, alpha=0.3)
            w = max(1, int(round(window_s / run.setup.period_s)))
            m = moving_rms(e, w)
            log.plot(*decimate(t, m, _points(log)), color=color, lw=1.6, label=f"{label}, RMS over {window_s:g} s")
            if np.any(m > 0):
                floor = min(floor, float(m[m > 0].min()))
        for ax in (lin, log):
            ax.axvspan(_duration(result) - tail_s, _duration(result), color="0.5", alpha=0.12, lw=0)
            _events(ax, result, text=ax is lin)
            ax.grid(True, alpha=0.3)
            ax.set_xlim(0.0, t_end)
        lin.axhline(0.0, color="k", lw=0.6, zorder=0)
        lin.set_ylabel(f"e{j + 1} (mrad)")
        lin.legend(title=f"joint {j + 1}", loc="lower center", bbox_to_anchor=(0.5, 1.0), fontsize=8, frameon=False)
        log.set_yscale("log", nonpositive="mask")
        log.yaxis.set_minor_locator(NullLocator())  # minor log ticks: many, slow, not needed
        log.set(xlabel="t (s)", ylabel=f"|e{j + 1}| (mrad)")
        if np.isfinite(floor):
            log.set_ylim(bottom=max(log.get_ylim()[0], floor / 10))
        log.legend(loc="lower left", fontsize=8)
    fig.suptitle(f"Adaptive vs non-adaptive computed torque — scenario {result.setup.scenario.name!r}"
                 f"  (shaded: last {tail_s:g} s)", fontsize=11)
    return fig
