"""`Frame`: the `can.Message` both nodes send, with a cheaper copy.

python-can's ``virtual`` bus deep-copies every frame for every receiver.  ``can.Message``'s
``__deepcopy__`` rebuilds the message through ``Message.__init__`` and copies ``data`` (a
bytearray) through the generic ``copy.deepcopy`` machinery, ~5 µs a frame: in lockstep, with
five frames a cycle, that was a fifth of the run.  `Frame` is a ``can.Message`` in every
other respect (same slots, same constructor, same behaviour on every bus); its copies assign
the fields directly.
"""

from __future__ import annotations

from typing import Any

import can


class Frame(can.Message):
    __slots__ = ()

    @classmethod
    def standard(cls, arbitration_id: int, data: bytes, timestamp: float, channel: Any = None,
                 is_rx: bool = False) -> "Frame":
        """A classical frame with an 11-bit id, built without ``Message.__init__``'s argument
        checks: the protocol's encoders already produced ``data`` of the right length.  The
        payload is kept as given (python-can's own frames hold a bytearray; every interface
        reads either)."""
        new = cls.__new__(cls)
        new.timestamp = timestamp
        new.arbitration_id = arbitration_id
        new.is_extended_id = False
        new.is_remote_frame = False
        new.is_error_frame = False
        new.channel = channel
        new.dlc = len(data)
        new.data = data  # bytes, as the encoders made them (immutable: buses may share a frame)
        new.is_fd = False
        new.is_rx = is_rx
        new.bitrate_switch = False
        new.error_state_indicator = False
        return new

    def __copy__(self) -> "Frame":
        new = Frame.__new__(Frame)
        new.timestamp = self.timestamp
        new.arbitration_id = self.arbitration_id
        new.is_extended_id = self.is_extended_id
        new.is_remote_frame = self.is_remote_frame
        new.is_error_frame = self.is_error_frame
        new.channel = self.channel
        new.dlc = self.dlc
        new.data = self.data
        new.is_fd = self.is_fd
        new.is_rx = self.is_rx
        new.bitrate_switch = self.bitrate_switch
        new.error_state_indicator = self.error_state_indicator
        return new

    def __deepcopy__(self, memo: dict[int, Any] | None) -> "Frame":
        new = self.__copy__()
        new.data = bytearray(self.data)  # the one mutable field; channel is a str or int
        return new
