"""Interoperability over SDO alone: python-canopen's BaseNode402 with no PDO view drives
``canarm sim`` to OPERATION ENABLED and reads the moving position by SDO (the script is
tests/interop/p402_sdo_master.py; udp_multicast inside ``scripts/in-private-net``)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from canarm.cli import main
from tests.test_realtime import IN_PRIVATE_NET, needs_netns

ROOT = Path(__file__).resolve().parent.parent
INTEROP = Path(__file__).with_name("interop")
GROUP = "239.74.163.3"


@needs_netns
@pytest.mark.parametrize("when", ["sync-first", "sync-late"])
def test_python_canopen_p402_over_sdo_alone_enables_and_reads_the_moving_position(tmp_path: Path, when: str) -> None:
    """``sync-late``: the enable sequence by SDO in operational before any SYNC (each write
    acts at once, although a synchronous RPDO maps 0x6040), the SYNC only for the torque."""
    pytest.importorskip("msgpack")
    eds = tmp_path / "canarm-drive.eds"
    assert main(["eds", "--out", str(eds)]) == 0  # the master gets only the EDS
    p = subprocess.run([str(IN_PRIVATE_NET), sys.executable, str(INTEROP / "p402_sdo_master.py"), GROUP, str(eds),
                        str(tmp_path), when], capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert p.returncode == 0, p.stderr[-3000:]
    seen = json.loads(p.stdout.strip().splitlines()[-1])
    assert seen["pdo_view"] == [0, 0]  # nothing by PDO
    assert seen["state_pre_operational"] == "SWITCH ON DISABLED"
    assert seen["position_pre_operational"] == 0  # joint 1 starts at 0 rad; the joint moves below
    assert seen["op_mode"] == "CYCLIC SYNCHRONOUS TORQUE"
    assert seen["state"] == "OPERATION ENABLED"
    p0, p1 = seen["position"]
    assert p1 - p0 > 1000 and seen["velocity"] > 0  # 40 Nm forward: the joint turns forward
    assert seen["torque_actual"] == 400
    assert seen["final_state"] == "SWITCHED ON"
