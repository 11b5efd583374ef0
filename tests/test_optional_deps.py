"""The base install stays light: the closed-form paper path never imports Pinocchio."""

from __future__ import annotations

import subprocess
import sys


def test_the_paper_path_does_not_import_pinocchio() -> None:
    code = (
        "import sys\n"
        "import canarm.cli, canarm.run.setup, controller.adaptive, firmware_sim.plant, dynamics.models, dynamics.inertia\n"
        "assert 'pinocchio' not in sys.modules, 'pinocchio was imported'\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


HEAVY = ("numpy", "matplotlib", "msgspec", "yaml", "can", "canopen", "cantools", "pinocchio", "dask", "distributed")


def _imported(argv: list[str], cwd: str) -> set[str]:
    """The HEAVY modules that one ``canarm`` call loads, run in a fresh interpreter."""
    code = (
        "import sys\n"
        "from canarm.cli import main\n"
        "try:\n"
        f"    code = main({argv!r})\n"
        "except SystemExit as exc:  # --help\n"
        "    code = exc.code\n"
        "assert code == 0, code\n"
        f"print('imported:', *(m for m in {HEAVY!r} if m in sys.modules))\n"
    )
    done = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True, cwd=cwd)
    return set(done.stdout.splitlines()[-1].split()[1:])  # after the command's own output


def test_help_and_validate_stay_light(tmp_path) -> None:
    """``--help`` parses arguments only; ``validate`` needs numpy (the controller's rules and
    the plant's stiffness check) and python-can (its interface list, the commissioning plans),
    nothing for plotting, URDF arms or clusters."""
    for argv in (["--help"], ["run", "--help"], ["sweep", "--help"], ["bench", "--help"]):
        assert _imported(argv, str(tmp_path)) == set(), argv
    assert _imported(["validate", "paper"], str(tmp_path)) & {"matplotlib", "cantools", "pinocchio", "dask",
                                                             "distributed"} == set()


def test_a_run_leaves_matplotlib_to_its_plotting_process(tmp_path) -> None:
    """``canarm run`` imports no matplotlib itself: without plots none is needed, with plots the
    forked plotting process (canarm.run.plotter) imports it and draws the PNGs."""
    run = ["run", "paper", "--duration", "0.05", "-q", "--out"]
    for out, extra in (("a", ["--no-plots"]), ("b", [])):
        loaded = _imported([*run, str(tmp_path / out), *extra], str(tmp_path))
        assert {"numpy", "can"} <= loaded and not loaded & {"matplotlib", "cantools", "pinocchio", "dask", "distributed"}
    assert not list((tmp_path / "a").glob("*.png"))
    assert len(list((tmp_path / "b").glob("*.png"))) == 8
