"""canarm.run.plots: the PNGs of a run (figures 3–8 of the paper, the estimate grid, the baseline
comparison), from a short real lockstep run."""

from __future__ import annotations

import dataclasses
import struct
from pathlib import Path

import numpy as np
import pytest

from canarm import scenario
from canarm.run.lockstep import RunResult, run_lockstep
from canarm.run.plots import decimate, moving_rms, steps, write_plots

PAPER_FIGURES = ["fig3_m1.png", "fig4_m2.png", "fig5_k1.png", "fig6_k2.png", "fig7_e1.png", "fig8_e2.png"]
RUN_FIGURES = [*PAPER_FIGURES, "estimates.png", "servo_error.png"]


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> tuple[RunResult, RunResult]:
    tmp = tmp_path_factory.mktemp("run")
    s = scenario.load("paper", ["timing.duration_s=0.5"])
    result = run_lockstep(s, tmp)
    (tmp / "b").mkdir()
    baseline = run_lockstep(s, tmp / "b", adaptive=False)
    assert result.status == baseline.status == "completed"
    return result, baseline


def png_size(path: Path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data.startswith(b"\x89PNG\r\n\x1a\n"), f"{path.name} is not a PNG"
    assert data[12:16] == b"IHDR"
    return struct.unpack(">II", data[16:24])


def check_pngs(paths: list[Path], out: Path, names: list[str]) -> None:
    assert paths == [out / n for n in names]
    for p in paths:
        assert p.is_file()
        assert p.stat().st_size > 10_000, f"{p.name}: {p.stat().st_size} bytes"
        w, h = png_size(p)
        assert w >= 600 and h >= 400, f"{p.name}: {w}x{h}"


def test_with_baseline(runs: tuple[RunResult, RunResult], tmp_path: Path) -> None:
    result, baseline = runs
    paths = write_plots(tmp_path, result, baseline)
    check_pngs(paths, tmp_path, [*RUN_FIGURES, "baseline_comparison.png"])
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(p.name for p in paths)


def test_without_baseline_and_repeatable(runs: tuple[RunResult, RunResult], tmp_path: Path) -> None:
    result, _ = runs
    first = write_plots(tmp_path, result)
    check_pngs(first, tmp_path, RUN_FIGURES)
    assert write_plots(tmp_path, result) == first  # no global figure state left behind


def test_non_adaptive_run_alone(runs: tuple[RunResult, RunResult], tmp_path: Path) -> None:
    _, baseline = runs
    check_pngs(write_plots(tmp_path, baseline), tmp_path, RUN_FIGURES)


def truncated(result: RunResult, k: int) -> RunResult:
    return dataclasses.replace(
        result, t_s=result.t_s[:k], estimates=result.estimates[:k], error_rad=result.error_rad[:k],
        position_rad=result.position_rad[:k], torque_Nm=result.torque_Nm[:k],
        true_parameters=result.true_parameters[:k], cycles_done=k)


@pytest.mark.parametrize("k", [0, 1])
def test_too_short_to_plot(runs: tuple[RunResult, RunResult], tmp_path: Path, k: int) -> None:
    result, baseline = runs
    assert write_plots(tmp_path, truncated(result, k), baseline) == []
    assert write_plots(tmp_path, RunResult(setup=result.setup, adaptive=True)) == []
    assert list(tmp_path.iterdir()) == []


def test_short_baseline_is_skipped(runs: tuple[RunResult, RunResult], tmp_path: Path) -> None:
    result, baseline = runs
    check_pngs(write_plots(tmp_path, result, truncated(baseline, 1)), tmp_path, RUN_FIGURES)


def test_decimate_bounds_points_and_keeps_extremes() -> None:
    t = np.arange(30_000) * 1e-3
    y = np.sin(t)
    y[12_345] = 50.0  # a one-cycle spike
    y[20_001] = -50.0
    tt, yy = decimate(t, y, 5000)
    assert len(tt) == len(yy) <= 5000
    assert yy.max() == 50.0 and yy.min() == -50.0
    assert np.all(np.diff(tt) >= 0)
    short = np.arange(10.0)
    assert decimate(short, short)[1] is short


def test_steps_is_exact() -> None:
    t = np.arange(10.0)
    v = np.array([4.0] * 5 + [6.0] * 5)
    ts, vs = steps(t, v)
    assert ts.tolist() == [0.0, 5.0, 9.0] and vs.tolist() == [4.0, 6.0, 6.0]


def test_moving_rms() -> None:
    e = np.full(100, -2.0)
    assert np.allclose(moving_rms(e, 10), 2.0)
    x = np.random.default_rng(0).normal(size=1000)
    m = moving_rms(x, 50)
    assert m[500] == pytest.approx(np.sqrt(np.mean(x[475:525] ** 2)))



def test_reused_panel_draws_as_a_fresh_figure(runs: tuple[RunResult, RunResult], tmp_path: Path) -> None:
    """Figures 3–8 share one figure and axes, emptied between PNGs: each PNG has the same pixels
    as its figure drawn alone on a fresh one, whatever the axes showed before (other limits,
    ticks, legend)."""
    from matplotlib.image import imread

    from canarm.run.plots import _error_figure, _parameter_figure, _Single

    result, _ = runs
    draws = {"m1": lambda ax, p: _parameter_figure(ax, p, result, "m1", 3, "sub"),
             "e1": lambda ax, p: _error_figure(ax, p, result, 0, 7, "sub"),
             "k2": lambda ax, p: _parameter_figure(ax, p, result, "k2", 6, "sub"),
             "e2": lambda ax, p: _error_figure(ax, p, result, 1, 8, "sub")}
    reused = _Single()
    for name, draw in draws.items():
        fresh = _Single()
        a, b = reused.save(draw(reused.ax, tmp_path / f"reused_{name}.png")), fresh.save(draw(fresh.ax, tmp_path / f"{name}.png"))
        assert np.array_equal(imread(a), imread(b)), name
    assert not np.array_equal(imread(tmp_path / "m1.png"), imread(tmp_path / "k2.png"))  # a test that can fail


def test_png_bytes_are_the_pixels_savefig_writes(runs: tuple[RunResult, RunResult], tmp_path: Path) -> None:
    """Our PNG writer (unfiltered rows, zlib level 1) against matplotlib's own savefig (Pillow):
    the same pixels, decoded by Pillow; RGBA is kept where a pixel is not opaque."""
    from matplotlib import rc_context
    from matplotlib.image import imread

    from canarm.run.plots import DPI, _error_figure, _Single, png_bytes

    result, _ = runs
    panel = _Single()
    _error_figure(panel.ax, tmp_path / "ours.png", result, 0, 7, "sub")
    with rc_context({"text.hinting": "no_hinting"}):  # as _write_png draws
        panel.fig.savefig(tmp_path / "theirs.png", dpi=DPI)
    panel.save(tmp_path / "ours.png")
    ours, theirs = imread(tmp_path / "ours.png"), imread(tmp_path / "theirs.png")
    assert ours.shape[2] == 3 and theirs.shape[2] == 4 and np.all(theirs[:, :, 3] == 1.0)
    assert np.array_equal(ours, theirs[:, :, :3])
    rgba = np.random.default_rng(0).integers(0, 256, size=(5, 7, 4), dtype=np.uint8)
    (tmp_path / "rgba.png").write_bytes(png_bytes(rgba))
    assert np.array_equal(np.round(imread(tmp_path / "rgba.png") * 255).astype(np.uint8), rgba)


def test_the_plotting_process_draws_the_same_pngs(runs: tuple[RunResult, RunResult], tmp_path: Path) -> None:
    import threading

    from canarm.run.plotter import Plotter

    result, baseline = runs
    (tmp_path / "here").mkdir()
    (tmp_path / "child").mkdir()
    here = write_plots(tmp_path / "here", result, baseline)
    with Plotter() as p:
        assert p.forked == (threading.active_count() == 1)
        child = p.write_plots(tmp_path / "child", result, baseline)
    assert [c.name for c in child] == [h.name for h in here]
    for c, h in zip(child, here):
        assert c.read_bytes() == h.read_bytes(), c.name


def test_a_failure_in_the_plotting_process_is_a_plot_error(runs: tuple[RunResult, RunResult], tmp_path: Path) -> None:
    from canarm.run.plotter import Plotter, PlotError

    result, _ = runs
    with Plotter() as p:
        if not p.forked:
            pytest.skip("this process has threads: no plotting process")
        with pytest.raises(PlotError, match="FileNotFoundError"):
            p.write_plots(tmp_path / "no-such-dir", result)
        proc = p._proc
    assert proc.exitcode == 0


def test_an_unused_plotting_process_exits_and_threads_mean_no_fork(runs: tuple[RunResult, RunResult],
                                                                   tmp_path: Path) -> None:
    import threading

    from canarm.run.plotter import Plotter

    with Plotter() as p:
        proc = p._proc
    assert proc is None or (not proc.is_alive() and proc.exitcode == 0)
    release = threading.Event()
    t = threading.Thread(target=release.wait)
    t.start()
    try:
        with Plotter() as p:
            assert not p.forked  # a process with another thread is not forked: drawn here
            check_pngs(p.write_plots(tmp_path, runs[0]), tmp_path, RUN_FIGURES)
    finally:
        release.set()
        t.join()


def test_the_plotting_process_ends_when_its_parent_dies() -> None:
    """A parent killed before it sends the run: the child sees its pipe close and exits, not
    waiting forever as an orphan (it closes its copy of the parent's end when it starts)."""
    import os
    import subprocess
    import sys
    import time

    code = ("import os\nfrom canarm.run.plotter import Plotter\np = Plotter().__enter__()\n"
            "print(p._proc.pid if p.forked else 0, flush=True)\nos._exit(0)\n")
    parent = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    pid = int(parent.stdout.readline())  # not to EOF: an orphaned child would hold the pipe open
    parent.wait()
    parent.stdout.close()
    if pid == 0:
        pytest.skip("no plotting process forked")
    deadline = time.monotonic() + 30.0  # it first finishes importing matplotlib
    while _running(pid) and time.monotonic() < deadline:
        time.sleep(0.1)
    alive = _running(pid)
    if alive:
        os.kill(pid, 9)  # the orphan this test made
    assert not alive


def _running(pid: int) -> bool:
    stat = Path(f"/proc/{pid}/stat")
    try:
        return stat.read_text().rsplit(") ", 1)[1][0] != "Z"
    except FileNotFoundError:
        return False


# ---------------------------------------------------------------- what the figures show (objects, not pixels)

@pytest.fixture(scope="module")
def tailed(tmp_path_factory: pytest.TempPathFactory) -> RunResult:
    """A run whose last output.tail_s is a part of it, as in the default run (5 s of 30)."""
    s = scenario.load("paper", ["timing.duration_s=8", "output.tail_s=2", "output.plots=false"])
    result = run_lockstep(s, tmp_path_factory.mktemp("tailed"))
    assert result.status == "completed"
    return result


def _labels(ax) -> list[str]:
    return [x for x in ax.get_legend_handles_labels()[1]]


def test_the_servo_error_is_in_mrad_with_a_panel_on_the_last_tail_s(tailed: RunResult) -> None:
    from canarm.run.plots import servo_error_figure, tail_rms

    fig = servo_error_figure(tailed)
    axes = fig.axes
    n = tailed.error_rad.shape[1]
    assert len(axes) == 2 * n  # per joint: the whole run, and its tail
    rms, tail_s = tail_rms(tailed)
    assert tail_s == pytest.approx(2.0)
    end = len(tailed.t_s) * tailed.setup.period_s
    for j in range(n):
        whole, tail = axes[2 * j], axes[2 * j + 1]
        assert whole.get_ylabel() == tail.get_ylabel() == f"e{j + 1} (mrad)"
        assert whole.get_xlim() == (0.0, pytest.approx(end))
        assert tail.get_xlim() == (pytest.approx(end - 2.0), pytest.approx(end))
        e_mrad = tailed.error_rad[:, j] * 1e3
        (line,) = [x for x in whole.lines if x.get_label().startswith(f"e{j + 1}")]
        assert np.max(np.abs(line.get_ydata())) == pytest.approx(np.max(np.abs(e_mrad)))  # mrad, not rad
        # the RMS as the terminal prints it ("RMS ... (mrad): e1 0.1471"), in the legend and the tail's title
        shown = f"{rms[j] * 1e3:.4f} mrad"
        assert f"RMS last 2 s: {shown}" in line.get_label() and f"RMS {shown}" in tail.get_title()
        # the tail's own scale: its data, not the first transient's
        k = int(round(2.0 / tailed.setup.period_s))
        peak = np.max(np.abs(e_mrad[-k:]))
        lo, hi = tail.get_ylim()
        assert lo <= -peak and hi >= peak and hi <= 1.2 * peak
        assert whole.get_ylim()[1] - whole.get_ylim()[0] > 2 * (hi - lo)  # the transient is larger
        assert "rad)" not in " ".join([whole.get_ylabel(), tail.get_ylabel(), *_labels(whole)]).replace("mrad", "")


def test_figures_7_and_8_are_in_mrad_with_the_tail_inset(tailed: RunResult, tmp_path: Path) -> None:
    from canarm.run.plots import _error_figure, _Single

    panel = _Single()
    _error_figure(panel.ax, tmp_path / "e1.png", tailed, 0, 7, "sub")
    ax = panel.ax
    assert ax.get_ylabel() == "e1 (mrad)" and "(mrad)" in ax.get_title()
    (inset,) = ax.child_axes
    end = len(tailed.t_s) * tailed.setup.period_s
    assert inset.get_xlim() == (pytest.approx(end - 2.0), pytest.approx(end)) and "last 2 s" in inset.get_title()
    panel.save(tmp_path / "e1.png")
    assert ax.child_axes == []  # the reused panel starts afresh


def test_every_estimate_panel_has_truth_bounds_estimate_and_limits_from_its_data(tailed: RunResult) -> None:
    from canarm.run.plots import estimates_figure

    fig = estimates_figure(tailed, range(len(tailed.setup.names)), "t")
    panels = [ax for ax in fig.axes if ax.get_visible()]
    assert len(panels) == len(tailed.setup.names)
    elements = None
    for j, ax in enumerate(panels):
        labels = _labels(ax)
        kinds = [x.split(" of ")[0].split(" (")[0].replace(f" {tailed.setup.names[j]}", "") for x in labels]
        elements = elements or kinds
        assert kinds == elements == ["estimate", "true", "outside the bounds [l, h]", "reset at l − δ, h + δ"]
        est, true = tailed.estimates[:, j], tailed.true_parameters[:, j]
        y0, y1 = ax.get_ylim()
        lo_d, hi_d = min(est.min(), true.min()), max(est.max(), true.max())
        assert y0 < lo_d and y1 > hi_d  # the whole estimate and the truth
        assert (y1 - y0) <= 1.5 * max(hi_d - lo_d, 0.1 * max(abs(lo_d), abs(hi_d)))  # no far bound flattens it
        shown = {round(y, 9) for line in ax.lines for y in np.atleast_1d(line.get_ydata())
                 if len(np.unique(line.get_ydata())) == 1}
        notes = " ".join(t.get_text() for t in ax.texts)
        for name, bound in (("l", tailed.setup.low[j]), ("h", tailed.setup.high[j])):
            if y0 <= bound <= y1:
                assert round(bound, 9) in shown, (tailed.setup.names[j], name, bound)
            else:
                assert f"{name} = {bound:g}" in notes, (tailed.setup.names[j], notes)
        assert ax.get_ylabel().startswith(tailed.setup.names[j]) and ax.get_xlabel() in ("t (s)", "")


def test_the_baseline_comparison_is_in_mrad(runs: tuple[RunResult, RunResult]) -> None:
    from canarm.run.plots import comparison_figure

    fig = comparison_figure(*runs)
    ylabels = [ax.get_ylabel() for ax in fig.axes]
    assert ylabels.count("e1 (mrad)") == 1 and ylabels.count("|e2| (mrad)") == 1
    assert all("mrad" in x for ax in fig.axes[:2] for x in _labels(ax) if "RMS last" in x)
