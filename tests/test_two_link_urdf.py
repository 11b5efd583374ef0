"""The paper's arm as a URDF through the generic n-joint path reproduces the closed-form paper
run: the issue's acceptance (final estimates to 1e-6 relative, traced servo errors to 1e-6 rad
at every traced row), here over 3 s; the README has the 30 s figures."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pinocchio")

from canarm import scenario  # noqa: E402
from canarm.run.lockstep import run_lockstep  # noqa: E402


def test_two_link_urdf_reproduces_the_closed_form_paper_run(tmp_path: Path) -> None:
    rows = {}
    for name in ("paper", "two-link-urdf"):
        out = tmp_path / name
        out.mkdir()
        r = run_lockstep(scenario.load(name, ["timing.duration_s=3"]), out)
        assert r.status == "completed", r.error
        rows[name] = np.loadtxt(out / "trace.csv", delimiter=",", skiprows=1)
    a, b = rows["paper"], rows["two-link-urdf"]
    assert a.shape == b.shape == (300, 21)  # t, 6 estimates, 2 errors, 2 positions, 2 torques, 6 true, 2 clamp codes
    np.testing.assert_allclose(b[-1, 1:7], a[-1, 1:7], rtol=1e-6)  # final estimates
    assert np.abs(b[:, 7:9] - a[:, 7:9]).max() <= 1e-6  # servo errors, every traced row
    assert not np.allclose(a[-1, 1:7], a[0, 1:7])  # the estimates did move
