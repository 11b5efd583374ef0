"""The buses of a real-time run: which python-can interfaces are accepted, opening one with
one clear error, where udp_multicast frames may go, and the frame kinds both sides count."""

from __future__ import annotations

import ipaddress
import itertools
import re
import socket
import sys
from typing import Any

from protocol.echo import ECHO_REPLY_ID, ECHO_REQUEST_ID
from protocol.frames import Function, cob_id

from ..scenario import ScenarioError
from ..scenario.schema import Bus

#: Interfaces whose buses exist only inside one process.
IN_PROCESS_INTERFACES = frozenset({"virtual"})
#: Interfaces that hand a sender's frames back to it (python-can's udp_multicast: IP multicast loop).
LOOPBACK_INTERFACES = frozenset({"udp_multicast"})
#: Interfaces that take no bitrate argument (the bitrate is the bus's, or there is none).
_NO_BITRATE = frozenset({"virtual", "udp_multicast", "socketcan", "socketcand"})


class BusOpenError(ScenarioError):
    """An unknown interface, or one that cannot be opened: one line for the user, exit 2."""


def check_interface(interface: str, channel: str) -> None:
    """Refuse, before anything starts, an interface python-can does not know, or a channel
    that cannot work on it."""
    import can

    valid = can.interfaces.VALID_INTERFACES
    if interface not in valid:
        raise BusOpenError(f"bus.interface: unknown python-can interface {interface!r} "
                           f"(python-can knows: {', '.join(sorted(valid))})")
    if interface == "udp_multicast":
        try:
            ok = ipaddress.ip_address(channel).is_multicast
        except ValueError:
            ok = False
        if not ok:
            raise BusOpenError(f"bus.channel: udp_multicast needs a multicast group as the channel "
                               f"(e.g. 239.74.163.2), got {channel!r}")


def _reason(exc: BaseException) -> str:
    text = str(exc) or type(exc).__name__
    cause = exc.__cause__ or exc.__context__
    if cause is not None and str(cause) and str(cause) not in text:
        text += f" ({cause})"
    return text


def open_bus(bus_cfg: Bus, channel: str | None = None) -> Any:
    """A python-can bus for the scenario's ``bus`` section (``channel`` overrides it), with
    ``bus.options`` passed through; a bus that cannot be opened is a `BusOpenError`."""
    import can

    interface = bus_cfg.interface
    channel = bus_cfg.channel if channel is None else channel
    check_interface(interface, channel)
    kwargs = dict(bus_cfg.options)
    if interface not in _NO_BITRATE:
        kwargs.setdefault("bitrate", bus_cfg.bitrate)
    try:
        bus = can.Bus(interface=interface, channel=channel, **kwargs)
    except (can.CanError, OSError, ImportError, ValueError, TypeError, RuntimeError) as exc:
        reason = _reason(exc)
        if interface == "socketcan" and not socketcan_available():
            reason += "; this kernel has no SocketCAN (AF_CAN)"
        if "msgpack" in reason:
            reason += "; install it with pip install 'canarm[udp]'"
        raise BusOpenError(f"bus.interface {interface!r}, channel {channel!r}: cannot open the bus: {reason}") from None
    if interface == "udp_multicast":
        try:
            own_group_only(bus, channel)
        except OSError as exc:
            bus.shutdown()
            raise BusOpenError(f"bus.interface 'udp_multicast', channel {channel!r}: cannot keep the bus to its own "
                               f"group: {exc}") from None
    return bus


#: Linux's IP_MULTICAST_ALL and IPV6_MULTICAST_ALL (include/uapi/linux/in.h, in6.h): not in
#: Python's socket module.
_MULTICAST_ALL = {socket.AF_INET: (socket.IPPROTO_IP, 49), socket.AF_INET6: (socket.IPPROTO_IPV6, 29)}


def own_group_only(bus: Any, group: str) -> None:
    """A udp_multicast bus hears its own group only.  python-can binds every such socket to
    the port on all addresses, and Linux then delivers to it the datagrams of every group any
    socket of the machine joined on that port (IP_MULTICAST_ALL, on by default): several buses,
    one group each, would hear each other.  The option is set through a duplicate of the bus's
    descriptor (`fileno`, python-can's public API), which shares the socket."""
    if not sys.platform.startswith("linux"):
        return
    family = socket.AF_INET6 if ipaddress.ip_address(group).version == 6 else socket.AF_INET
    level, option = _MULTICAST_ALL[family]
    dup = socket.fromfd(bus.fileno(), family, socket.SOCK_DGRAM)
    try:
        dup.setsockopt(level, option, 0)
    finally:
        dup.close()


_private_ids = itertools.count()


def open_private_pair(bus_cfg: Bus, tag: str, channel: str | None = None) -> tuple[Any, Any]:
    """The controller's and the drives' buses on a channel of their own (an in-process
    interface such as ``virtual``), so that runs in one process never hear each other; if the
    second cannot be opened, the first is shut down again.  ``channel``: the bus's (default
    ``bus.channel``)."""
    channel = f"{bus_cfg.channel if channel is None else channel}-{tag}-{next(_private_ids)}"
    first = open_bus(bus_cfg, channel)
    try:
        return first, open_bus(bus_cfg, channel)
    except BaseException:
        first.shutdown()
        raise


def open_buses(bus_cfg: Bus, channels: list[str], tag: str | None = None) -> tuple[list[Any], list[Any]]:
    """One bus per channel (``bus.buses``): the controller's, and with ``tag`` (an in-process
    interface) the drives' too, each pair private as in `open_private_pair`; what was opened
    is shut down again if one cannot be."""
    ctrl: list[Any] = []
    sim: list[Any] = []
    try:
        for ch in channels:
            if tag is None:
                ctrl.append(open_bus(bus_cfg, ch))
            else:
                a, b = open_private_pair(bus_cfg, tag, ch)
                ctrl.append(a)
                sim.append(b)
    except BaseException:
        for b in [*ctrl, *sim]:
            b.shutdown()
        raise
    return ctrl, sim


def socketcan_available() -> bool:
    """Can this kernel open a raw CAN socket at all?"""
    if not hasattr(socket, "AF_CAN"):
        return False
    try:
        socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW).close()
    except OSError:
        return False
    return True


def leaves_host_warning(interface: str) -> str | None:
    """udp_multicast sends to the default interface's network unless this process sits in a
    network namespace that has nothing but loopback."""
    if interface != "udp_multicast":
        return None
    try:
        names = [n for _, n in socket.if_nameindex() if n != "lo"]
    except OSError:
        return None
    if not names:
        return None
    return ("udp_multicast: this network namespace has interfaces besides lo "
            f"({', '.join(names)}), so frames may leave this machine; run inside scripts/in-private-net")


def log_channel(channel: str) -> str:
    """A candump-safe channel name for bus.log."""
    return re.sub(r"[^\w-]", "-", channel) or "canarm"


def kind_table(nodes: list[int]) -> dict[int, str]:
    """COB-ID → frame kind for the ids of this run."""
    out = {Function.NMT: "NMT", Function.SYNC: "SYNC", ECHO_REQUEST_ID: "ECHO", ECHO_REPLY_ID: "ECHO"}
    for n in nodes:
        for fn, name in ((Function.TPDO1, "TPDO1"), (Function.TPDO2, "TPDO2"), (Function.RPDO1, "RPDO1"),
                         (Function.HEARTBEAT, "HEARTBEAT")):
            out[cob_id(fn, n)] = name
        out[cob_id(Function.SYNC, n)] = "EMCY"
    return out


#: Frame kinds counted on both sides for the lost-frame balance.  Heartbeats are left out:
#: the drives produce them for their whole life, the controller listens only while it runs.
BALANCED_KINDS = ("SYNC", "RPDO1", "NMT", "TPDO1", "TPDO2", "EMCY")
FROM_CONTROLLER = ("SYNC", "RPDO1", "NMT")
