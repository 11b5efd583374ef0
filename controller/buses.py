"""Several CAN buses as one master: the drives of an arm spread over classic CAN buses.

Six drives at 1 kHz do not fit one 1 Mbit/s bus (about 148 % with TPDO2), so the arm's joints
are split over buses, each with its own `CanMaster`, its own SYNC and its own channel.
`MasterGroup` presents them with `CanMaster`'s interface, joint-indexed in the arm's order
(joint j is the j-th node of the concatenated bus node lists): the runner sends every bus's
SYNC, takes feedback from all of them before the control law runs, and `write` sends every
command in the same cycle.  bus.log shows each frame with its own bus's channel.
"""

from __future__ import annotations

from collections import Counter
from typing import Sequence

from protocol.nmt import NmtCommand

from .adaptive import JointState
from .node import CanMaster


class _MergedEmcy(list):
    """The EMCYs of every bus with arm-wide joint indices; ``clear`` clears them at the source
    (the supervisor drains ``master.emcy`` with a loop and ``clear()``)."""

    def __init__(self, masters: Sequence[CanMaster], offsets: Sequence[int]) -> None:
        super().__init__((t, off + j, e) for m, off in zip(masters, offsets) for t, j, e in m.emcy)
        self._masters = masters

    def clear(self) -> None:
        super().clear()
        for m in self._masters:
            m.emcy.clear()


class _JointView:
    """A joint-indexed list over the buses' per-joint lists (``sdo_listening``, ``sdo_inbox``):
    reading and assigning ``view[j]`` reach bus master ``m``'s own ``[local j]``."""

    def __init__(self, masters: Sequence[CanMaster], name: str) -> None:
        self._where = [(getattr(m, name), j) for m in masters for j in range(len(m.nodes))]

    def __len__(self) -> int:
        return len(self._where)

    def __getitem__(self, j: int):  # noqa: ANN204
        seq, local = self._where[j]
        return seq[local]

    def __setitem__(self, j: int, value) -> None:  # noqa: ANN001
        seq, local = self._where[j]
        seq[local] = value

    def __iter__(self):  # noqa: ANN204
        return (seq[local] for seq, local in self._where)


class _ForeignWatches:
    """The buses' `ForeignFrameWatch`es as one (what the supervisor reads): a policy set on
    all, new foreign ids and their counts from every bus."""

    def __init__(self, masters: Sequence[CanMaster]) -> None:
        self._watches = [m.foreign for m in masters]

    @property
    def policy(self) -> str:
        return self._watches[0].policy

    @policy.setter
    def policy(self, policy: str) -> None:
        for w in self._watches:
            w.policy = policy

    @property
    def quick_stops(self) -> bool:
        return self._watches[0].quick_stops

    @property
    def counts(self) -> Counter:
        return sum((w.counts for w in self._watches), Counter())

    def take_new(self) -> list[int]:
        return [cid for w in self._watches for cid in w.take_new()]


class MasterGroup:
    """`CanMaster`'s interface over one master per bus (joint order: bus by bus)."""

    def __init__(self, masters: Sequence[CanMaster]) -> None:
        self.masters = list(masters)
        self._sizes = [len(m.nodes) for m in self.masters]
        self._offsets = [sum(self._sizes[:i]) for i in range(len(self._sizes))]
        for m, off in zip(self.masters, self._offsets):
            m.joint_offset = off
        self.nodes = [n for m in self.masters for n in m.nodes]
        self.foreign = _ForeignWatches(self.masters)
        self._joint = [(m, j) for m in self.masters for j in range(len(m.nodes))]
        self.sdo_listening = _JointView(self.masters, "sdo_listening")
        self.sdo_inbox = _JointView(self.masters, "sdo_inbox")

    # -- per-joint commissioning (SDO), on the joint's own bus ------------------------------------
    def send_sdo(self, j: int, data: bytes, timestamp: float) -> None:
        m, local = self._joint[j]
        m.send_sdo(local, data, timestamp)

    def configure(self, j: int, plan, found) -> None:  # noqa: ANN001 - controller.commissioning types
        m, local = self._joint[j]
        m.configure(local, plan, found)

    def rebooted(self, j: int) -> None:
        m, local = self._joint[j]
        m.rebooted(local)

    @property
    def bootups(self) -> list[tuple[float, int]]:
        return [(t, off + j) for m, off in zip(self.masters, self._offsets) for t, j in m.bootups]

    def take_bootups(self) -> list[tuple[float, int]]:
        return sorted((t, off + j) for m, off in zip(self.masters, self._offsets) for t, j in m.take_bootups())

    @property
    def left_operational(self) -> list[int]:
        return [off + j for m, off in zip(self.masters, self._offsets) for j in m.left_operational]

    def take_left_operational(self) -> list[int]:
        return [off + j for m, off in zip(self.masters, self._offsets) for j in m.take_left_operational()]

    def torques_Nm(self, raws: Sequence[int]) -> list[float]:
        out: list[float] = []
        for m, off, n in zip(self.masters, self._offsets, self._sizes):
            out.extend(m.torques_Nm(raws[off:off + n]))
        return out

    @property
    def scalings(self) -> list:
        return self._cat("scalings")

    @property
    def max_torques_Nm(self) -> list[float]:
        return self._cat("max_torques_Nm")

    @property
    def own_max_torques_Nm(self) -> list[float]:
        return self._cat("own_max_torques_Nm")

    @property
    def limit_warnings(self) -> list[str]:
        return self._cat("limit_warnings")

    @property
    def limit_source(self) -> list[int]:
        return self._cat("limit_source")

    @property
    def clamped(self) -> list[int]:
        """This cycle's clamp codes, joint by joint (a list built per call: the loop asks once a cycle)."""
        return self._cat("clamped")

    @property
    def clamped_any(self) -> bool:
        """The last write clamped some joint's torque."""
        return any(m.clamped_any for m in self.masters)

    @property
    def peak_clamped_Nm(self) -> list[float]:
        return self._cat("peak_clamped_Nm")

    @property
    def peak_clamped_s(self) -> list:
        return self._cat("peak_clamped_s")

    @property
    def statuswords(self) -> list[int]:
        return self._cat("statuswords")

    @property
    def limit_active(self) -> list[int]:
        return self._cat("limit_active")

    @property
    def limit_active_first_s(self) -> list:
        return self._cat("limit_active_first_s")

    @property
    def master_node(self) -> int:
        return self.masters[0].master_node

    @master_node.setter
    def master_node(self, node: int) -> None:
        for m in self.masters:
            m.master_node = node

    @property
    def counted_sync(self) -> bool:
        return self.masters[0].counted_sync

    @counted_sync.setter
    def counted_sync(self, on: bool) -> None:
        for m in self.masters:
            m.counted_sync = on

    @property
    def heartbeat_period_s(self) -> float:
        return self.masters[0].heartbeat_period_s

    @heartbeat_period_s.setter
    def heartbeat_period_s(self, period: float) -> None:  # each bus's drives consume the master's heartbeat
        for m in self.masters:
            m.heartbeat_period_s = period

    def heartbeat(self, timestamp: float) -> None:
        for m in self.masters:
            m.heartbeat(timestamp)

    # -- clocks and logging, pushed to every bus --------------------------------------------------
    @property
    def now_s(self) -> float:
        return self.masters[0].now_s

    @now_s.setter
    def now_s(self, t: float) -> None:
        for m in self.masters:
            m.now_s = t

    @property
    def listener(self):  # noqa: ANN201 - a python-can Listener or None
        return self.masters[0].listener

    @listener.setter
    def listener(self, listener) -> None:  # noqa: ANN001
        for m in self.masters:
            m.listener = listener

    # -- sending ----------------------------------------------------------------------------------
    def send_sync(self, timestamp: float) -> None:
        """Every bus's SYNC, one after the other, at the same cycle time."""
        for m in self.masters:
            m.send_sync(timestamp)

    def write(self, torques_Nm: Sequence[float], controlwords: Sequence[int], timestamp: float) -> list[int]:
        raws: list[int] = []
        for m, off, n in zip(self.masters, self._offsets, self._sizes):
            raws.extend(m.write(torques_Nm[off:off + n], controlwords[off:off + n], timestamp))
        return raws

    def send_nmt(self, command: NmtCommand, timestamp: float, node: int = 0) -> None:
        for m in self.masters:
            if node == 0 or node in m.nodes:
                m.send_nmt(command, timestamp, node)

    def clamp_torque(self, torque_Nm: float, j: int = 0) -> int:
        m, local = self._joint[j]
        return m.clamp_torque(torque_Nm, local)

    # -- receiving --------------------------------------------------------------------------------
    def poll(self, timeout_s: float = 0.0, count: int | None = None) -> int:
        """Every frame already received on every bus (``count`` is per-bus: see the lockstep
        runner, which polls ``masters`` one by one)."""
        if count is not None:
            raise ValueError("MasterGroup.poll: poll each bus's master with its own count")
        return sum(m.poll(timeout_s if i == 0 else 0.0) for i, m in enumerate(self.masters))

    def read(self) -> JointState:
        pos: list[float] = []
        vel: list[float] = []
        for m in self.masters:
            s = m.read()
            pos.extend(s.position)
            vel.extend(s.velocity)
        return JointState(pos, vel)

    # -- state, joint-indexed ---------------------------------------------------------------------
    def _cat(self, name: str) -> list:
        return [x for m in self.masters for x in getattr(m, name)]

    @property
    def fresh(self) -> list[bool]:
        return self._cat("fresh")

    @property
    def states(self) -> list:
        return self._cat("states")

    @property
    def heartbeat_s(self) -> list:
        return self._cat("heartbeat_s")

    @property
    def booted(self) -> list[bool]:
        return self._cat("booted")

    @property
    def nmt_states(self) -> list:
        return self._cat("nmt_states")

    @property
    def last_controlwords(self) -> list[int]:
        return self._cat("last_controlwords")

    @property
    def error_codes(self) -> list[int]:
        return self._cat("error_codes")

    @property
    def torque_actual_raw(self) -> list[int]:
        return self._cat("torque_actual_raw")

    @property
    def emcy(self) -> _MergedEmcy:
        return _MergedEmcy(self.masters, self._offsets)

    @property
    def all_fresh(self) -> bool:
        return all(m.all_fresh for m in self.masters)

    @property
    def all_enabled(self) -> bool:
        return all(m.all_enabled for m in self.masters)

    def enable_controlwords(self) -> list[int]:
        return [w for m in self.masters for w in m.enable_controlwords()]

    # -- counters ---------------------------------------------------------------------------------
    @property
    def sent(self) -> int:
        return sum(m.sent for m in self.masters)

    @property
    def tx(self) -> Counter:
        return sum((m.tx for m in self.masters), Counter())

    @property
    def rx(self) -> Counter:
        return sum((m.rx for m in self.masters), Counter())

    @property
    def rx_errors(self) -> Counter:
        return sum((m.rx_errors for m in self.masters), Counter())

    @property
    def ignored(self) -> Counter:
        return sum((m.ignored for m in self.masters), Counter())

    @property
    def error_frames(self) -> int:
        return sum(m.error_frames for m in self.masters)

    def frame_counts(self) -> dict[str, int]:
        out: Counter = Counter()
        for m in self.masters:
            out.update(m.frame_counts())
        return dict(out)

    def frame_counts_by_bus(self) -> dict[str, dict[str, int]]:
        return {str(m.channel_name): m.frame_counts() for m in self.masters}


__all__ = ["MasterGroup"]
