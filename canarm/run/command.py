"""The bodies of the commands that run one scenario in lockstep, or look at one: ``canarm run``
(without --realtime), ``validate``, ``scenarios`` and ``dbc``.  cli.py parses and calls them."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from .. import scenario as scn
from ..usage import EXIT_INTERRUPTED, EXIT_OK, EXIT_RUN_FAILED, EXIT_USAGE, UsageError, out_dir

if TYPE_CHECKING:  # annotations only: ``canarm validate`` and ``dbc`` need no run machinery
    from .plotter import Plotter
    from .records import RunResult


def lockstep(args: argparse.Namespace, s: scn.Scenario) -> int:
    """``canarm run`` in lockstep: the run, its baseline if asked, report.json, the plots."""
    from .lockstep import run_lockstep
    from .plotter import Plotter
    from .report import summary_table

    if any(getattr(args, f, None) is not None for f in ("interface", "channel", "bitrate")) or args.bus_option:
        raise UsageError("--interface, --channel, --bitrate and --bus-option need --realtime "
                         "(lockstep runs on private in-process virtual buses)")
    mcap = getattr(args, "mcap", False)
    if mcap:
        from ..analyze.mcapfile import require_mcap

        require_mcap()
    from .feasibility import warn
    from .setup import build

    warn(build(s))  # before the run: the torque the trajectory needs against each joint's limit
    out = out_dir(args.out, s.name)
    progress = None if args.quiet else sys.stderr
    with Plotter(fork=s.output.plots) as plotter:  # imports matplotlib in a child while the loop runs
        result = run_lockstep(s, out, progress=progress, label=s.name, stop=args.stop)
        baseline = None
        if s.output.compare_baseline and result.adaptive and result.status == "completed":
            base_dir = out / "baseline"
            base_dir.mkdir(exist_ok=True)
            baseline = run_lockstep(s, base_dir, adaptive=False, progress=progress,
                                    label=f"{s.name} (non-adaptive)", stop=args.stop)
        report = write_outputs(out, result, baseline, plotter)
    if mcap and result.cycles_done > 0:  # from the outputs, after the run: the loop is untouched
        from ..analyze.mcapfile import write_run_mcap

        write_run_mcap(out)
    if result.status in ("bringup_failed", "protocol_error"):  # a drive that does not answer: the set-up, not the run
        print(f"canarm: error: {result.error} (report: {out}/report.json)", file=sys.stderr)
        return EXIT_USAGE
    print(summary_table(report))
    print(f"outputs: {out}/ (report.json, trace.csv, bus.log{', run.mcap' if mcap else ''}"
          f"{', plots' if s.output.plots else ''})")
    if result.status == "interrupted" or (baseline is not None and baseline.status == "interrupted"):
        return EXIT_INTERRUPTED
    return EXIT_OK if result.status == "completed" else EXIT_RUN_FAILED


def write_outputs(out: Path, result: RunResult, baseline: RunResult | None = None,
                  plotter: Plotter | None = None) -> dict[str, Any]:
    """What ``canarm run`` writes after the loop (trace.csv and bus.log are written during it):
    report.json, and the PNGs unless the scenario turns them off or the run was interrupted,
    drawn by ``plotter`` (its child process), else here. Returns the report. `canarm.bench`
    times this in its own process."""
    from .plotter import Plotter
    from .report import build_report, write_json

    report = build_report(result, baseline)
    write_json(out / "report.json", report)
    if result.setup.scenario.output.plots and result.cycles_done > 1 and result.status != "interrupted":
        (plotter or Plotter(fork=False)).write_plots(out, result, baseline)  # matplotlib only now
    return report


def feasibility(s: scn.Scenario, strict: bool) -> None:
    """The torque the desired trajectory needs against each joint's limit (`feasibility`): a
    warning line per joint over it, or with ``strict`` one error line naming them (exit 2)."""
    from .feasibility import needs
    from .setup import build

    setup = build(s)
    setup.controller()  # the controller's own checks (SPR, bounds) run here too
    over = [x for x in needs(setup) if not x.fits]
    if over and strict:
        raise UsageError("; ".join(x.line() for x in over) + " (--strict)")
    for x in over:
        print(f"canarm: warning: {x.line()}", file=sys.stderr)


def validate(args: argparse.Namespace, s: scn.Scenario) -> int:
    feasibility(s, getattr(args, "strict", False))
    print(f"{s.name}: valid")
    return EXIT_OK


def scenarios() -> int:
    print("\n".join(scn.packaged()))
    return EXIT_OK


def dbc(args: argparse.Namespace, s: scn.Scenario) -> int:
    from protocol.dbc import dbc_text

    from ..commission.plans import pdo_frames
    from ..scenario.drives import power_on_scaling

    text = dbc_text(
        nodes=s.bus.nodes,
        scaling=power_on_scaling(s, s.bus.nodes[0]),  # the units in force: 0x608F, 0x6091, 0x607E, 0x60A9
        pdos=pdo_frames(s),  # the mapping the master writes (drives.*.rpdo / tpdo)
        master_node=s.master.node_id,
    )
    if args.out in (None, "-"):
        sys.stdout.write(text)
    else:
        try:
            Path(args.out).write_bytes(text.encode())
        except OSError as exc:
            raise UsageError(f"--out {args.out}: cannot write ({exc.strerror})") from None
        print(f"wrote {args.out}")
    return EXIT_OK
