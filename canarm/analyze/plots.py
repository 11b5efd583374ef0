"""The analysis PNGs: SYNC jitter histogram, TPDO latency per node, and a timeline of bus load
with NMT states and EMCY marks.  matplotlib's Agg canvas without pyplot and the PNG writer of
the run plots (`canarm.png.png_bytes`), as every canarm plot."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from ..png import png_bytes
from .engine import LOAD_BIN_S, Analysis

__all__ = ["write_plots", "PLOT_FILES"]

PLOT_FILES = ("analyze_sync_jitter.png", "analyze_latency.png", "analyze_timeline.png")
DPI = 100


def _figure(w: float, h: float, rows: int = 1, left: float = 0.1) -> tuple[Figure, list[Any]]:
    fig = Figure(figsize=(w, h), dpi=DPI)
    FigureCanvasAgg(fig)
    axes = [fig.add_subplot(rows, 1, i + 1) for i in range(rows)]
    fig.subplots_adjust(left=left, right=0.97, top=1 - 0.35 / h, bottom=0.55 / h, hspace=0.6)
    return fig, axes


def _save(fig: Figure, path: Path) -> Path:
    fig.canvas.draw()
    path.write_bytes(png_bytes(np.asarray(fig.canvas.buffer_rgba())))
    fig.clear()
    return path


def write_plots(out: Path, a: Analysis, report: dict[str, Any]) -> list[Path]:
    buses = [b for _i, b in sorted(a.buses.items())]
    files = []
    fig, axes = _figure(7.5, 2.6 * len(buses) + 0.6, len(buses))
    for ax, b, r in zip(axes, buses, report["buses"]):
        if b.sync_interval.n:
            edges, counts = b.sync_interval.histogram(80)
            ax.bar(edges[:-1] / 1e3, counts, width=np.diff(edges) / 1e3, align="edge", color="tab:blue")
            ax.set_yscale("log")
            j = r["sync_jitter_us"]
            ax.set_title(f"{b.name}: SYNC interval ({b.syncs:,} SYNCs; jitter p99 {j['p99']:.1f} us, "
                         f"max {j['max']:.1f} us)" if j["n"] else f"{b.name}: SYNC interval", fontsize=9)
        else:
            ax.set_title(f"{b.name}: no SYNC", fontsize=9)
        ax.set_xlabel("interval between SYNCs (us)")
        ax.set_ylabel("count")
    files.append(_save(fig, out / PLOT_FILES[0]))

    fig, axes = _figure(7.5, 2.8 * len(buses) + 0.6, len(buses), left=0.17)
    for ax, b in zip(axes, buses):
        labels, data = [], []
        for n, s in sorted(b.nodes.items()):
            for what, sample in (("first TPDO", s.tpdo_first), ("last TPDO", s.tpdo_last),
                                 ("RPDO slack", s.rpdo_slack)):
                if sample.n:
                    p = sample.percentiles([0.1, 50, 99, 99.9])
                    labels.append(f"{n}: {what}")
                    data.append((p, sample.lo, sample.hi))
        if data:
            y = np.arange(len(data))
            for i, (p, lo, hi) in enumerate(data):
                ax.plot([lo / 1e3, hi / 1e3], [i, i], color="0.7", lw=1)
                ax.plot([p[0] / 1e3, p[3] / 1e3], [i, i], color="tab:blue", lw=4)
                ax.plot([p[1] / 1e3], [i], "o", color="tab:red")
                ax.plot([p[2] / 1e3], [i], "|", color="k", ms=10)
            ax.set_yticks(y, labels, fontsize=7)
            ax.invert_yaxis()
        ax.set_xlabel("us after the SYNC (slack: before the next SYNC)  grey min-max, blue p0.1-p99.9, "
                      "red p50, | p99", fontsize=7)
        ax.set_title(f"{b.name}: response latency per node", fontsize=9)
    files.append(_save(fig, out / PLOT_FILES[1]))

    fig, axes = _figure(9.0, 2.8 * len(buses) + 0.6, len(buses))
    for ax, b, r in zip(axes, buses, report["buses"]):
        load = b.load_bins * 100.0 / (r["bitrate"] * LOAD_BIN_S)
        t = (np.arange(load.size) + 0.5) * LOAD_BIN_S
        ax.plot(t, load, color="tab:blue", lw=0.8, label="bus load per 100 ms")
        ax.set_ylabel("load (%)")
        ax.set_xlabel("capture time (s)")
        top = float(load.max()) if load.size else 1.0
        nodes = sorted(b.nodes.items())
        for k, (n, s) in enumerate(nodes):
            y = top * (1.1 + 0.08 * k)
            for i, st in enumerate(s.states):
                end = s.states[i + 1]["t_s"] if i + 1 < len(s.states) else (b.t_last or st["t_s"])
                colour = {5: "tab:green", 0x7F: "tab:orange", 4: "tab:red", 0: "k"}.get(st["code"], "0.5")
                ax.plot([st["t_s"], end], [y, y], color=colour, lw=3, solid_capstyle="butt")
            ax.text(0, y, f" node {n}", fontsize=6, va="bottom")
            for e in s.emcy:
                ax.plot([e["t_s"]], [y], "v", color="tab:red", ms=6)
        ax.set_ylim(0, top * (1.2 + 0.08 * len(nodes)) + 1e-9)
        ax.set_title(f"{b.name}: bus load; NMT state per node (green operational, orange pre-operational, "
                     f"red stopped); v EMCY", fontsize=8)
    files.append(_save(fig, out / PLOT_FILES[2]))
    return files
