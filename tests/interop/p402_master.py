"""An independent master commissions canarm's drive: python-canopen's RemoteNode and
BaseNode402, given only the EDS from ``canarm eds``, against ``canarm sim`` over
udp_multicast.  Run inside ``scripts/in-private-net`` (tests/test_interop.py does); prints
one JSON object with what it saw.  It writes only what a generic master writes (PDO setup,
0x6060, the controlword): nothing canarm-specific.  This is also the worked example of
docs/drive-units.md.

    usage: p402_master.py GROUP EDS OUT_DIR
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import canopen
from canopen.profiles.p402 import BaseNode402

NODE = 1
SYNC_PERIOD_S = 0.005


def main(group: str, eds: str, out_dir: str, master: Callable[[str, str], dict] | None = None) -> dict:
    """Start ``canarm sim`` on ``group``, run ``master`` (this file's BaseNode402 session by
    default) against it with ``eds``, stop the sim; ``master``'s findings."""
    sim = subprocess.Popen(
        [sys.executable, "-m", "canarm.cli", "sim", "paper", "--interface", "udp_multicast", "--channel", group,
         "--json", str(Path(out_dir) / "sim.json"), "--idle-timeout", "3", "--no-rt", "--no-cpu", "--quiet"],
        stdout=subprocess.PIPE, text=True)
    try:
        assert sim.stdout is not None
        ready = sim.stdout.readline()
        assert ready.startswith("canarm sim: ready"), ready
        return (master or _master)(group, eds)
    finally:
        sim.terminate()
        sim.wait(10)


def _master(group: str, eds: str) -> dict:
    seen: dict = {}
    network = canopen.Network()
    network.connect(interface="udp_multicast", channel=group)
    try:
        node = BaseNode402(NODE, eds)
        # BaseNode402 waits 0.2-0.8 s per step by default; a loaded machine needs longer
        node.TIMEOUT_SWITCH_OP_MODE = node.TIMEOUT_SWITCH_STATE_FINAL = 5.0
        node.TIMEOUT_SWITCH_STATE_SINGLE = node.TIMEOUT_CHECK_TPDO = 2.0
        network.add_node(node)
        node.sdo.RESPONSE_TIMEOUT = 1.0
        node.nmt.wait_for_heartbeat(2.0)  # the drive's 0x1017 heartbeat: pre-operational
        # SDO uploads: expedited (0x1000, 0x1018) and segmented (0x1008)
        seen["device_type"] = node.sdo[0x1000].raw
        seen["identity"] = [node.sdo[0x1018][i].raw for i in (1, 2, 3, 4)]
        seen["device_name"] = node.sdo[0x1008].raw
        seen["rated_torque_mNm"] = node.sdo[0x6076].raw
        # nothing canarm-specific: the drive powers up as a CiA 301 device does (0x1006 = 0,
        # 0x1019 = 0: SYNC without a counter, as python-canopen sends it; no RPDO deadline)
        seen["power_on"] = {"1006": node.sdo[0x1006].raw, "1019": node.sdo[0x1019].raw,
                            "1400:05": node.sdo[0x1400][5].raw, "1016:01": node.sdo[0x1016][1].raw}
        node.setup_402_state_machine()  # reads every PDO's configuration over SDO
        # the only PDO setup: TPDO2 at every SYNC (BaseNode402 waits 0.2 s for a statusword TPDO)
        node.tpdo[2].trans_type = 1
        node.tpdo[2].save()
        seen["tpdo2_transmission"] = node.sdo[0x1801][2].raw
        seen["pdo_read"] = {"rpdo1": [v.index for v in node.rpdo[1]], "tpdo1": [v.index for v in node.tpdo[1]],
                            "tpdo2": [v.index for v in node.tpdo[2]]}
        network.sync.start(SYNC_PERIOD_S)
        node.nmt.state = "OPERATIONAL"
        node.rpdo[1]["Target torque"].raw = 0
        node.rpdo[1].start(SYNC_PERIOD_S)
        node.op_mode = "CYCLIC SYNCHRONOUS TORQUE"
        seen["op_mode"] = node.op_mode
        node.state = "OPERATION ENABLED"
        seen["state"] = node.state
        node.tpdo[1].wait_for_reception(1.0)
        p0, v0 = node.tpdo[1]["Position actual value"].raw, node.tpdo[1]["Velocity actual value"].raw
        node.rpdo[1]["Target torque"].raw = 400  # 40 % of 0x6076: 40 Nm at joint 1
        time.sleep(0.4)
        node.tpdo[1].wait_for_reception(1.0)
        p1, v1 = node.tpdo[1]["Position actual value"].raw, node.tpdo[1]["Velocity actual value"].raw
        seen["position"] = [p0, p1]
        seen["velocity"] = [v0, v1]
        seen["torque_actual"] = node.tpdo[2]["Torque actual value"].raw
        node.rpdo[1]["Target torque"].raw = 0
        node.state = "SWITCHED ON"
        seen["final_state"] = node.state
        node.rpdo[1].stop()
        network.sync.stop()
        node.nmt.state = "PRE-OPERATIONAL"
    finally:
        network.disconnect()
    return seen


if __name__ == "__main__":
    print(json.dumps(main(*sys.argv[1:4])))
