"""The summary table and PNG plots of a sweep, from the rows of ``results.csv``.

Plots fit the study's axes:

* one grid axis: ``convergence_vs_<axis>.png``, convergence time per parameter and RMS servo
  error against the axis (medians over the samples of each value);
* two or more grid axes: ``heatmap_convergence.png`` (median convergence time per parameter
  over the first two axes) and ``heatmap_servo_error.png`` (median RMS servo error);
* Monte-Carlo (random axes, or repeated samples): ``mc_convergence.png``, ``mc_final_error.png``
  and ``mc_servo_error.png`` (distributions), and ``mc_scatter.png`` (the slowest parameter's
  convergence time against each random axis).

A run that did not converge counts as "slower than any" in a median (+inf), so a median that
is not finite means most runs there did not converge; it is drawn as such, not dropped.
Uses ``matplotlib.figure.Figure`` on an Agg canvas (no pyplot), like ``canarm.run.plots``.
"""

from __future__ import annotations

import math
from collections import Counter
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
from matplotlib import colormaps
from matplotlib.colors import LogNorm, Normalize
from matplotlib.figure import Figure
from matplotlib.ticker import FuncFormatter

from ..run.plots import _figure, _save
from .hashing import canonical
from .store import parse_cell
from .study import Study

UNITS = {"m": "kg", "k": "N·m", "v": "N·m·s/rad"}


class Rows:
    """The rows of ``results.csv`` with typed access by column."""

    def __init__(self, study: Study, rows: Sequence[Mapping[str, str]]) -> None:
        self.study = study
        self.cells = list(rows)
        self.completed = np.array([r["status"] == "completed" for r in self.cells], dtype=bool)
        self.failed = np.array([r["failed"] == "true" for r in self.cells], dtype=bool)

    def __len__(self) -> int:
        return len(self.cells)

    def num(self, col: str) -> np.ndarray:
        """A column as floats, NaN where empty."""
        out = np.full(len(self.cells), math.nan)
        for i, r in enumerate(self.cells):
            v = parse_cell(r.get(col, ""))
            if isinstance(v, (int, float)) and not isinstance(v, bool):
                out[i] = float(v)
        return out

    def conv(self, col: str) -> np.ndarray:
        """A convergence-time column: NaN (failed run) stays NaN, not converged is +inf."""
        t = self.num(col)
        return np.where(self.completed & np.isnan(t), math.inf, t)

    def grid_index(self, key: str) -> np.ndarray:
        """For each row, the position of its value of grid axis ``key`` in the study's list."""
        pos = {canonical(v): i for i, v in enumerate(self.study.grid[key])}
        return np.array([pos[canonical(parse_cell(r[key]))] for r in self.cells], dtype=int)

    @property
    def duration_s(self) -> float:
        sim = self.num("simulated_s")
        return float(np.nanmax(sim)) if np.any(np.isfinite(sim)) else float(self.study.base["timing"]["duration_s"])


def _median(x: np.ndarray) -> float:
    """Median of the finite-or-inf entries (NaN: failed runs, left out); NaN if none."""
    x = x[~np.isnan(x)]
    return float(np.median(x)) if len(x) else math.nan


def _unit(name: str) -> str:
    return UNITS.get(name[:1], "")


def _slug(key: str) -> str:
    return key.replace(".", "_")


def _plain_log_labels(ax: Any, which: str = "y") -> None:
    """Tick labels of a log axis as plain numbers (0.3, not 3×10⁻¹); within a decade every
    minor tick is labelled, over more only the 2s and 5s."""
    lo, hi = ax.get_ylim() if which == "y" else ax.get_xlim()
    every = hi / lo < 10 if lo > 0 else False
    axis = ax.yaxis if which == "y" else ax.xaxis
    axis.set_major_formatter(FuncFormatter(lambda v, _pos: f"{v:g}"))
    axis.set_minor_formatter(FuncFormatter(
        lambda v, _pos: f"{v:.2g}" if every or f"{v:.0e}"[0] in "25" else ""))


def _numeric(values: Sequence[Any]) -> bool:
    return all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)


def _label(v: Any) -> str:
    return f"{v:.4g}" if _numeric([v]) else canonical(v) if isinstance(v, (list, dict)) else str(v)


# ---------------------------------------------------------------- summary

def _fmt(x: float, spec: str = ".2f") -> str:
    return "n/c" if x == math.inf else "-" if not math.isfinite(x) else format(x, spec)


def summary_table(study: Study, rows: Sequence[Mapping[str, str]]) -> str:
    t = Rows(study, rows)
    n, ok = len(t), int(t.completed.sum())
    lines = [f"sweep {study.name}: {n} points, {ok} completed, {int(t.failed.sum())} failed",
             f"convergence band: {study.convergence.text()}", ""]
    lines.append(f"{'parameter':<10}{'converged':>11}{'median s':>10}{'p90 s':>9}{'max s':>9}"
                 f"{'median |err| %':>16}{'max |err| %':>13}")
    for p in study.names:
        c = t.conv(f"converge_s_{p}")[t.completed]
        conv = c[np.isfinite(c)]
        true, err = t.num(f"true_{p}")[t.completed], t.num(f"error_{p}")[t.completed]
        with np.errstate(divide="ignore", invalid="ignore"):
            pct = np.abs(100.0 * err / true)
        pct = pct[np.isfinite(pct)]
        q = [float(np.quantile(conv, f)) if len(conv) else math.nan for f in (0.5, 0.9, 1.0)]
        lines.append(f"{p:<10}{f'{len(conv)}/{ok}':>11}{_fmt(q[0]):>10}{_fmt(q[1]):>9}{_fmt(q[2]):>9}"
                     f"{_fmt(float(np.median(pct)) if len(pct) else math.nan):>16}"
                     f"{_fmt(float(np.max(pct)) if len(pct) else math.nan):>13}")
    if ok:
        tail = study.base["output"]["tail_s"]
        for what, col in ((f"RMS servo error over the last {tail:g} s", "rms"), ("max |servo error|", "max")):
            parts = []
            for j in range(1, study.n_joints + 1):
                x = t.num(f"{col}_e{j}_rad")[t.completed] * 1e3
                parts.append(f"e{j} median {np.median(x):.4g}, max {np.max(x):.4g}")
            lines.append(f"{what} (mrad): " + ";  ".join(parts))
        resets = t.num("resets")[t.completed]
        lines.append(f"resets: {int(np.nansum(resets))} in total, in {int(np.sum(resets > 0))} of {ok} runs")
        clamped = t.num("clamped_percent")[t.completed]
        if np.any(clamped > 0):
            invalid = sum(1 for r, c in zip(t.cells, t.completed) if c and r.get("valid_rehearsal") == "false")
            lines.append(f"torque limit: clamped in {int(np.sum(clamped > 0))} of {ok} runs (max {np.nanmax(clamped):.1f} % "
                         f"of the cycles); {invalid} not a valid rehearsal (the drives' torque limit)")
    if t.failed.any():
        reasons = Counter(r["reason"] or r["status"] for r in t.cells if r["failed"] == "true")
        lines.append(f"failed runs ({int(t.failed.sum())}), by reason:")
        for reason, count in reasons.most_common(5):
            lines.append(f"  {count:>5} x {reason}")
        if len(reasons) > 5:
            lines.append(f"  ... and {len(reasons) - 5} other reasons (see the reason column of results.csv)")
    cells = math.prod(len(v) for v in study.grid.values()) if study.grid else 0
    if 0 < cells <= 60:
        lines += ["", *_grid_table(t)]
    return "\n".join(lines)


def _grid_table(t: Rows) -> list[str]:
    """One line per grid point: medians over its samples."""
    study = t.study
    keys = list(study.grid)
    idx = np.column_stack([t.grid_index(k) for k in keys])
    w = [max(len(k), *(len(_label(v)) for v in study.grid[k])) + 2 for k in keys]
    joints = range(1, study.n_joints + 1)
    head = "".join(f"{k:>{wk}}" for k, wk in zip(keys, w))
    head += f"{'runs':>6}{'failed':>8}{'converged':>11}{'converge s':>12}" + "".join(f"{f'rms e{j} mrad':>14}" for j in joints)
    head += f"{'clamped %':>11}"
    out = [head]
    for combo in np.ndindex(*(len(study.grid[k]) for k in keys)):
        m = np.all(idx == combo, axis=1)
        ok = m & t.completed
        c = t.conv("converge_s")[ok]
        line = "".join(f"{_label(study.grid[k][i]):>{wk}}" for k, i, wk in zip(keys, combo, w))
        line += f"{int(m.sum()):>6}{int((m & t.failed).sum()):>8}{f'{int(np.isfinite(c).sum())}/{int(ok.sum())}':>11}"
        line += f"{_fmt(_median(c)):>12}"
        for j in joints:
            x = t.num(f"rms_e{j}_rad")[ok] * 1e3
            line += f"{_fmt(float(np.median(x)) if len(x) else math.nan, '.4g'):>14}"
        x = t.num("clamped_percent")[ok]
        line += f"{_fmt(float(np.median(x)) if len(x) else math.nan, '.3g'):>11}"
        out.append(line)
    return out


# ---------------------------------------------------------------- plots

def write_plots(out_dir: Path, study: Study, rows: Sequence[Mapping[str, str]]) -> list[Path]:
    """The PNGs that fit the study's axes; returns their paths."""
    t = Rows(study, rows)
    out_dir = Path(out_dir)
    paths: list[Path] = []
    if len(study.grid) == 1:
        paths.append(_against_axis(out_dir, t, next(iter(study.grid))))
    elif len(study.grid) >= 2:
        paths += _heatmaps(out_dir, t)
    if study.random or (not study.grid and study.samples > 1):
        paths += _distributions(out_dir, t)
        if study.random:
            paths.append(_scatter(out_dir, t))
    return paths


def _x_axis(ax: Any, key: str, values: Sequence[Any]) -> np.ndarray:
    """Positions of the axis values; numeric axes as numbers (log when they span decades)."""
    if _numeric(values):
        x = np.asarray(values, dtype=float)
        if np.all(x > 0) and x.max() / x.min() >= 30:
            ax.set_xscale("log")
        ax.set_xlabel(key)
        return x
    x = np.arange(len(values), dtype=float)
    ax.set_xticks(x, [_label(v) for v in values], rotation=30, ha="right", fontsize=8)
    ax.set_xlabel(key)
    return x


def _against_axis(out_dir: Path, t: Rows, key: str) -> Path:
    study = t.study
    values = study.grid[key]
    gi = t.grid_index(key)
    dur = t.duration_s
    fig = _figure(8.5, 7.5, left=0.12, right=0.78, top=0.92, bottom=0.09, hspace=0.12)
    ax1, ax2 = fig.subplots(2, 1, sharex=True)
    x = _x_axis(ax2, key, values)
    for j, p in enumerate(study.names):
        c = t.conv(f"converge_s_{p}")
        med = np.array([_median(c[(gi == i) & t.completed]) for i in range(len(values))])
        y = np.where(np.isinf(med), dur, med)
        ax1.plot(x, y, marker="o", ms=4, color=f"C{j}", label=p)
        nc = np.isinf(med)
        if nc.any():
            ax1.plot(x[nc], y[nc], ls="none", marker="o", ms=8, mfc="none", mec=f"C{j}")
        if study.samples > 1:
            ok = t.completed & np.isfinite(c)
            ax1.plot(x[gi[ok]], c[ok], ls="none", marker=".", ms=2, color=f"C{j}", alpha=0.35)
    ax1.axhline(dur, color="0.5", ls=":", lw=1)
    ax1.text(1.01, dur, "not converged\nwithin the run", transform=ax1.get_yaxis_transform(), va="center", fontsize=8)
    ax1.set_ylim(0, dur * 1.05)
    ax1.set_ylabel("convergence time (s)")
    ax1.legend(loc="upper left", bbox_to_anchor=(1.01, 0.85), frameon=False, fontsize=9,
               title="median over\nsamples" if study.samples > 1 else None, title_fontsize=8)
    ax1.grid(True, alpha=0.3)
    for j in range(1, study.n_joints + 1):
        r = t.num(f"rms_e{j}_rad") * 1e3
        med = np.array([_median(r[(gi == i) & t.completed]) for i in range(len(values))])
        ax2.plot(x, med, marker="o", ms=4, color=f"C{j + 5}", label=f"e{j}")
    failed = np.array([np.sum((gi == i) & t.failed) for i in range(len(values))])
    if failed.any():
        ax2.plot(x[failed > 0], np.full(np.sum(failed > 0), 0.02), transform=ax2.get_xaxis_transform(),
                 ls="none", marker="x", color="C3", ms=9, label="failed run(s)")
    ax2.set_yscale("log")
    _plain_log_labels(ax2)
    ax2.set_ylabel(f"RMS servo error, last {study.base['output']['tail_s']:g} s (mrad)")
    ax2.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False, fontsize=9)
    ax2.grid(True, which="both", alpha=0.3)
    n = len(t)
    fig.suptitle(f"sweep {study.name}: convergence (band {study.convergence.tolerance_percent:g} %) "
                 f"against {key}\n{n} runs, {int(t.failed.sum())} failed", fontsize=10)
    return _save(fig, out_dir / f"convergence_vs_{_slug(key)}.png")


def _cells(t: Rows, values: np.ndarray, kx: str, ky: str) -> tuple[np.ndarray, np.ndarray]:
    """Per (y, x) cell of two grid axes: the median of ``values`` over completed rows (other
    axes and samples pooled), and the number of failed rows."""
    ix, iy = t.grid_index(kx), t.grid_index(ky)
    nx, ny = len(t.study.grid[kx]), len(t.study.grid[ky])
    med = np.full((ny, nx), math.nan)
    failed = np.zeros((ny, nx), dtype=int)
    for a in range(ny):
        for b in range(nx):
            m = (ix == b) & (iy == a)
            med[a, b] = _median(values[m & t.completed])
            failed[a, b] = int(np.sum(m & t.failed))
    return med, failed


def _heatmap(ax: Any, t: Rows, med: np.ndarray, failed: np.ndarray, kx: str, ky: str, *,
             vmin: float, vmax: float, log: bool = False, fmt: str = ".1f") -> Any:
    study = t.study
    norm = LogNorm(vmin, vmax) if log else Normalize(vmin, vmax)
    # Not converged (+inf) is drawn in the colour map's "over" colour, failed (NaN) as "bad".
    shown = np.ma.masked_invalid(np.where(np.isinf(med), vmax * 1e6, med))
    cmap = colormaps["viridis"].with_extremes(bad="0.88", over="#e7a9a0")
    im = ax.imshow(shown, origin="lower", aspect="auto", cmap=cmap, norm=norm, interpolation="nearest")
    ny, nx = med.shape
    for a in range(ny):
        for b in range(nx):
            v = med[a, b]
            text = "n/c" if v == math.inf else "failed" if math.isnan(v) else format(v, fmt)
            if failed[a, b] and math.isfinite(v):
                text += f"\n({failed[a, b]} failed)"
            dark = math.isfinite(v) and norm(v) < 0.5
            ax.text(b, a, text, ha="center", va="center", fontsize=6.5, color="w" if dark else "k")
    ax.set_xticks(range(nx), [_label(v) for v in study.grid[kx]], fontsize=7, rotation=45 if nx > 6 else 0)
    ax.set_yticks(range(ny), [_label(v) for v in study.grid[ky]], fontsize=7)
    ax.set_xlabel(kx, fontsize=8)
    ax.set_ylabel(ky, fontsize=8)
    return im


def _heatmaps(out_dir: Path, t: Rows) -> list[Path]:
    study = t.study
    kx, ky = list(study.grid)[:2]
    pooled = f" (medians; {', '.join(list(study.grid)[2:])} pooled)" if len(study.grid) > 2 else " (medians)"
    dur = t.duration_s
    panels = [("all parameters", "converge_s"), *((p, f"converge_s_{p}") for p in study.names)]
    cols = 4
    rows = -(-len(panels) // cols)
    height = 3.4 * rows + 1.0
    fig = _figure(4.0 * cols, height, left=0.05, right=0.93, top=1 - 0.75 / height, bottom=0.8 / height,
                  hspace=0.6, wspace=0.35)
    axes = fig.subplots(rows, cols, squeeze=False).ravel()
    im = None
    for ax, (title, col) in zip(axes, panels):
        med, failed = _cells(t, t.conv(col), kx, ky)
        im = _heatmap(ax, t, med, failed, kx, ky, vmin=0.0, vmax=dur)
        ax.set_title(f"{title}: convergence time (s)", fontsize=9)
    for ax in axes[len(panels):]:
        ax.set_visible(False)
    if im is not None:
        fig.colorbar(im, cax=fig.add_axes((0.945, 0.2, 0.012, 0.6)), label="s")
    fig.suptitle(f"sweep {study.name}: time after which each estimate stays within ±"
                 f"{study.convergence.tolerance_percent:g} % of the truth{pooled}; n/c = not converged "
                 f"within the {dur:g} s run", fontsize=10)
    paths = [_save(fig, out_dir / "heatmap_convergence.png")]

    n = study.n_joints
    fig = _figure(5.5 * n, 4.6, left=0.08, right=0.95, top=0.84, bottom=0.16, wspace=0.35)
    axes = fig.subplots(1, n, squeeze=False).ravel()
    meds = [_cells(t, t.num(f"rms_e{j}_rad") * 1e3, kx, ky) for j in range(1, n + 1)]
    finite = np.concatenate([m[np.isfinite(m)] for m, _ in meds]) if meds else np.array([])
    finite = finite[finite > 0]
    lo, hi = (float(finite.min()), float(finite.max())) if len(finite) else (1e-3, 1.0)
    if hi <= lo:
        hi = lo * 10
    for j, (ax, (med, failed)) in enumerate(zip(axes, meds), start=1):
        im = _heatmap(ax, t, med, failed, kx, ky, vmin=lo, vmax=hi, log=True, fmt=".3g")
        ax.set_title(f"RMS servo error e{j} (mrad), last {study.base['output']['tail_s']:g} s", fontsize=9)
        _plain_log_labels(fig.colorbar(im, ax=ax, label="mrad").ax)
    fig.suptitle(f"sweep {study.name}: RMS servo error{pooled}", fontsize=10)
    paths.append(_save(fig, out_dir / "heatmap_servo_error.png"))
    return paths


def _grid_of(n: int, w: float = 4.0, h: float = 3.0, cols: int = 3) -> tuple[Figure, np.ndarray]:
    cols = min(cols, n)
    rows = -(-n // cols)
    H = h * rows + 0.9
    fig = _figure(w * cols, H, left=0.07, right=0.98, top=1 - 0.7 / H, bottom=0.5 / H + 0.04, hspace=0.55, wspace=0.3)
    axes = fig.subplots(rows, cols, squeeze=False).ravel()
    for ax in axes[n:]:
        ax.set_visible(False)
    return fig, axes


def _distributions(out_dir: Path, t: Rows) -> list[Path]:
    study = t.study
    ok = t.completed
    n_ok = int(ok.sum())
    dur = t.duration_s
    names = study.names
    head = f"sweep {study.name}: {len(t)} runs, {int(t.failed.sum())} failed"
    paths = []

    fig, axes = _grid_of(len(names))
    for ax, p in zip(axes, names):
        c = t.conv(f"converge_s_{p}")[ok]
        conv = c[np.isfinite(c)]
        ax.hist(conv, bins=np.linspace(0, dur, 31), color="C0")
        med = f", median {np.median(conv):.2f} s" if len(conv) else ""
        ax.set_title(f"{p}: {len(conv)}/{n_ok} converged{med}", fontsize=9)
        ax.set_xlabel("convergence time (s)", fontsize=8)
        ax.set_xlim(0, dur)
    fig.suptitle(f"{head}; convergence time (band {study.convergence.text()})", fontsize=10)
    paths.append(_save(fig, out_dir / "mc_convergence.png"))

    fig, axes = _grid_of(len(names))
    for ax, p in zip(axes, names):
        true, err = t.num(f"true_{p}")[ok], t.num(f"error_{p}")[ok]
        with np.errstate(divide="ignore", invalid="ignore"):
            pct = 100.0 * err / true
        pct = pct[np.isfinite(pct)]
        if len(pct):
            ax.hist(pct, bins=30, color="C1")
            ax.axvline(0, color="k", lw=0.8)
            band = study.convergence.tolerance_percent
            ax.axvspan(-band, band, color="C2", alpha=0.12, lw=0)
            inside = np.mean(np.abs(pct) <= band)
            ax.set_title(f"{p}: {inside:.0%} within ±{band:g} %, median {np.median(pct):+.1f} %", fontsize=9)
        ax.set_xlabel(f"final error of {p} (% of the true value)", fontsize=8)
    fig.suptitle(f"{head}; final estimate error (band shaded)", fontsize=10)
    paths.append(_save(fig, out_dir / "mc_final_error.png"))

    n = study.n_joints
    fig, axes = _grid_of(2 * n, 5.0, 3.0, cols=2)
    tail = study.base["output"]["tail_s"]
    for j in range(1, n + 1):
        for ax, (col, what) in zip(axes[(j - 1) * 2:], (("rms", f"RMS e{j}, last {tail:g} s"), ("max", f"max |e{j}|"))):
            x = t.num(f"{col}_e{j}_rad")[ok] * 1e3
            x = x[np.isfinite(x) & (x > 0)]
            if len(x):
                bins = np.geomspace(x.min(), x.max() * 1.0001, 31) if x.max() > x.min() else 10
                ax.hist(x, bins=bins, color="C4")
                ax.set_xscale("log")
                _plain_log_labels(ax, "x")
                ax.set_title(f"{what}: median {np.median(x):.3g} mrad", fontsize=9)
            ax.set_xlabel("mrad", fontsize=8)
    fig.suptitle(f"{head}; servo error", fontsize=10)
    paths.append(_save(fig, out_dir / "mc_servo_error.png"))
    return paths


def _scatter(out_dir: Path, t: Rows) -> Path:
    """Per random axis: the worse joint's RMS servo error of each run against the axis value,
    coloured by how many parameters converged in that run (failed runs marked at the bottom)."""
    study = t.study
    keys = list(study.random)
    fig, axes = _grid_of(len(keys), 4.0, 3.0)
    ok = t.completed
    rms = np.nanmax(np.column_stack([t.num(f"rms_e{j}_rad") for j in range(1, study.n_joints + 1)]), axis=1) * 1e3
    converged = np.sum(np.column_stack([np.isfinite(t.conv(f"converge_s_{p}")) for p in study.names]), axis=1)
    r = len(study.names)
    cmap = colormaps["viridis"].resampled(r + 1)
    sc = None
    for ax, key in zip(axes, keys):
        x = t.num(key)
        sc = ax.scatter(x[ok], rms[ok], c=converged[ok], cmap=cmap, vmin=-0.5, vmax=r + 0.5, s=9)
        ax.set_yscale("log")
        if t.failed.any():
            ax.plot(x[t.failed], np.full(int(t.failed.sum()), 0.02), transform=ax.get_xaxis_transform(),
                    ls="none", marker="x", ms=6, color="C3", label="failed run")
            ax.legend(fontsize=7, loc="upper right")
        _plain_log_labels(ax)
        ax.set_xlabel(key, fontsize=8)
        ax.set_ylabel("RMS servo error (mrad)", fontsize=8)
        ax.grid(True, which="both", alpha=0.3)
    if sc is not None:
        fig.subplots_adjust(right=0.9)
        cb = fig.colorbar(sc, cax=fig.add_axes((0.925, 0.25, 0.012, 0.5)), ticks=range(r + 1))
        cb.set_label(f"parameters converged (of {r})")
    tail = study.base["output"]["tail_s"]
    fig.suptitle(f"sweep {study.name}: RMS servo error over the last {tail:g} s (worse joint) against each random "
                 f"axis; colour: parameters within ±{study.convergence.tolerance_percent:g} % for good", fontsize=10)
    return _save(fig, out_dir / "mc_scatter.png")
