"""p402_master.py's session (python-canopen's BaseNode402 against ``canarm sim``), captured
on the wire as a bystander would: a python-can Notifier with a Logger on its own
udp_multicast socket in the same network namespace, written as candump -L text.  Run inside
``scripts/in-private-net`` (tests/test_analyze.py does); prints p402_master's JSON.

    usage: capture_p402.py GROUP EDS OUT_DIR      (writes OUT_DIR/capture.log)
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import can

sys.path.insert(0, str(Path(__file__).resolve().parent))
import p402_master  # noqa: E402


class _OnThisInterface(can.Listener):
    """Log each frame as received on the capturing socket, as candump names its interface
    (a udp_multicast frame otherwise carries whatever channel its sender set, or none)."""

    def __init__(self, logger: can.Listener, channel: str) -> None:
        self.logger, self.channel = logger, channel

    def on_message_received(self, msg: can.Message) -> None:
        msg.channel = self.channel
        self.logger.on_message_received(msg)

    def stop(self) -> None:
        self.logger.stop()


def main(group: str, eds: str, out_dir: str) -> dict:
    bus = can.Bus(interface="udp_multicast", channel=group)
    logger = _OnThisInterface(can.Logger(str(Path(out_dir) / "capture.log")), "mcast0")
    notifier = can.Notifier(bus, [logger])
    try:
        return p402_master.main(group, eds, out_dir)
    finally:
        notifier.stop()
        logger.stop()
        bus.shutdown()


if __name__ == "__main__":
    print(json.dumps(main(*sys.argv[1:4])))
