"""A foreign master that uses SDO alone: python-canopen's BaseNode402 with
``setup_402_state_machine(read_pdos=False)`` (its PDO view empty, so it writes the
controlword and reads the statusword by SDO) takes ``canarm sim`` to OPERATION ENABLED in
cyclic synchronous torque, sets a target torque by SDO and reads the moving position by SDO.
The SYNC that cyclic synchronous torque acts on is python-canopen's own producer (no counter).

It does only what python-canopen's documentation tells its user: the EDS from ``canarm eds``,
``network.sync.start``, ``nmt.state``, ``op_mode``, ``state`` and ``sdo[...]``; it writes no
object of the drive's configuration.  Run inside ``scripts/in-private-net``
(tests/test_interop_sdo.py does); prints one JSON object with what it saw.

With ``sync-late`` the master enables the drive in operational before it starts its SYNC
(the controlword by SDO acts at once, as CANopenNode writes the OD variable at once), and
starts the SYNC only for the target torque.

    usage: p402_sdo_master.py GROUP EDS OUT_DIR [sync-late]
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import canopen
from canopen.profiles.p402 import BaseNode402

sys.path.insert(0, str(Path(__file__).resolve().parent))
import p402_master  # noqa: E402

NODE = 1
SYNC_PERIOD_S = 0.01


SYNC_LATE = False


def main(group: str, eds: str, out_dir: str) -> dict:
    return p402_master.main(group, eds, out_dir, master=_master)  # the same canarm sim around it


def _master(group: str, eds: str) -> dict:
    seen: dict = {}
    network = canopen.Network()
    network.connect(interface="udp_multicast", channel=group)
    try:
        node = BaseNode402(NODE, eds)
        # BaseNode402 waits 0.2-0.8 s per step by default; a loaded machine needs longer
        node.TIMEOUT_SWITCH_OP_MODE = node.TIMEOUT_SWITCH_STATE_FINAL = 5.0
        node.TIMEOUT_SWITCH_STATE_SINGLE = 2.0
        network.add_node(node)
        node.sdo.RESPONSE_TIMEOUT = 1.0
        node.setup_402_state_machine(read_pdos=False)  # no PDO: controlword and statusword by SDO
        seen["pdo_view"] = [len(node.rpdo_pointers), len(node.tpdo_pointers)]
        seen["state_pre_operational"] = node.state  # 0x6041 by SDO before any SYNC
        seen["position_pre_operational"] = node.sdo["Position actual value"].raw
        if not SYNC_LATE:
            network.sync.start(SYNC_PERIOD_S)
        node.nmt.state = "OPERATIONAL"
        node.op_mode = "CYCLIC SYNCHRONOUS TORQUE"
        seen["op_mode"] = node.op_mode
        node.state = "OPERATION ENABLED"
        seen["state"] = node.state
        if SYNC_LATE:
            network.sync.start(SYNC_PERIOD_S)
        p0 = node.sdo["Position actual value"].raw
        node.sdo["Target torque"].raw = 400  # 40 % of 0x6076: 40 Nm at joint 1
        time.sleep(0.5)
        p1 = node.sdo["Position actual value"].raw
        seen["position"] = [p0, p1]
        seen["velocity"] = node.sdo["Velocity actual value"].raw
        seen["torque_actual"] = node.sdo["Torque actual value"].raw
        node.sdo["Target torque"].raw = 0
        node.state = "SWITCHED ON"
        seen["final_state"] = node.state
        network.sync.stop()
        node.nmt.state = "PRE-OPERATIONAL"
    finally:
        network.disconnect()
    return seen


if __name__ == "__main__":
    SYNC_LATE = sys.argv[4:5] == ["sync-late"]
    print(json.dumps(main(*sys.argv[1:4])))
