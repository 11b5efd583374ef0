"""Bus integrity as the master sees it: frames with its own COB-IDs that it did not send, and
EMCY frames that are warnings rather than faults.

A well-formed frame with one of the master's own transmit ids (SYNC, NMT, RPDO1 to one of its
nodes) that this master did not send means a second master or a misconfigured node on the
bus.  A malformed one (e.g. a too-short RPDO1) is not: it raises the decoder's ProtocolError,
which the master counts and ignores, as it does any malformed frame.
On an interface that loops the master's own frames back to it (udp_multicast), those
arrive in the order they were sent; `ForeignFrameWatch` matches each against the frames
sent and still unmatched, so that only a frame nobody here sent counts as foreign.

An EMCY alone does not say whether the drive is in fault: a drive that discards a too-short
RPDO1 sends EMCY 0x8210 and stays enabled.  The statusword says whether it faulted, and the
master's supervision reacts to that at once; `emcy_quick_stops` says whether an EMCY with an
error code stops the drives anyway (``controller.on_emcy_warning: quick_stop``).
"""

from __future__ import annotations

from collections import Counter, deque
from collections.abc import Mapping, Sequence

from protocol.frames import Function
from protocol.nmt import decode_nmt
from protocol.pdo_default import decode_rpdo1
from protocol.sync import decode_sync

FOREIGN_POLICIES = ("quick_stop", "record")
EMCY_POLICIES = ("record", "quick_stop")

#: Sent frames still waiting for their loopback; far more than a cycle's worth.
_ECHO_WINDOW = 512
#: How far past an unmatched head a loopback may be found (the head's echo was lost).
_RESYNC = 16


class ForeignFrameWatch:
    """``sent(cid, data)`` for every frame the master sends; ``received(cid, data) -> bool``
    for every received frame with one of ``own_ids`` (SYNC, NMT and the RPDO1 of each node in
    ``rpdo1_nodes``, id → node): True when it is foreign, a ProtocolError when it is malformed.
    Foreign frames are counted by id in ``counts``; ``pending`` lists the ids seen for the
    first time since the last ``take_new()``."""

    def __init__(self, rpdo1_nodes: Mapping[int, int], *, loopback: bool, policy: str = "quick_stop") -> None:
        if policy not in FOREIGN_POLICIES:
            raise ValueError(f"controller.on_foreign_frames: expected one of {', '.join(FOREIGN_POLICIES)}, got {policy!r}")
        self._rpdo1_nodes = dict(rpdo1_nodes)
        self.own_ids = frozenset({int(Function.SYNC), int(Function.NMT), *self._rpdo1_nodes})
        self.loopback = loopback
        self.policy = policy
        self.enabled = True  # off: every own-id frame counts as this master's (see `received`)
        self.counts: Counter[int] = Counter()
        self.pending: list[int] = []
        self._sent: deque[tuple[int, bytes]] = deque(maxlen=_ECHO_WINDOW)

    def sent(self, cid: int, data: bytes) -> None:
        # only frames whose echo comes back through `received`: an SDO or heartbeat echo is
        # never matched, and a long commissioning without SYNC would push the own ids' echoes
        # beyond the resync window
        if self.loopback and cid in self.own_ids:
            self._sent.append((cid, bytes(data)))

    def received(self, cid: int, data: bytes) -> bool:
        if not self.enabled or (self.loopback and self._match((cid, bytes(data)))):
            return False
        self._decode(cid, data)  # a malformed frame is not a second master's: ProtocolError
        if not self.counts[cid]:
            self.pending.append(cid)
        self.counts[cid] += 1
        return True

    def _decode(self, cid: int, data: bytes) -> None:
        if cid == Function.SYNC:
            decode_sync(data)
        elif cid == Function.NMT:
            decode_nmt(data)
        else:
            decode_rpdo1(self._rpdo1_nodes[cid], data)

    def _match(self, key: tuple[int, bytes]) -> bool:
        q = self._sent
        for i, k in enumerate(q):
            if i >= _RESYNC:
                return False
            if k == key:
                for _ in range(i + 1):  # the ones before it lost their loopback
                    q.popleft()
                return True
        return False

    def take_new(self) -> Sequence[int]:
        if not self.pending:
            return ()  # the common case, once per cycle: no allocation
        new, self.pending = self.pending, []
        return new

    @property
    def quick_stops(self) -> bool:
        return self.policy == "quick_stop"


def emcy_quick_stops(policy: str, error_code: int) -> bool:
    """Does this EMCY stop the drives by itself?  Only an error code under the
    ``quick_stop`` policy; under ``record`` the statusword decides."""
    if policy not in EMCY_POLICIES:
        raise ValueError(f"controller.on_emcy_warning: expected one of {', '.join(EMCY_POLICIES)}, got {policy!r}")
    return error_code != 0 and policy == "quick_stop"
