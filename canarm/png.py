"""PNG files from pixels, for every canarm plot (the run's, the analysis', the sweep's): below
the rooms that draw, so that none of them imports another's plotting to write a file."""

from __future__ import annotations

import struct
import zlib

import numpy as np


def png_bytes(rgba: np.ndarray) -> bytes:
    """A PNG of an 8-bit (height, width, 4) image: RGB when every pixel is opaque (a plot on its
    white background), each row unfiltered (PNG filter 0), deflated at zlib level 1.

    ``savefig`` hands the pixels to Pillow, which tries five filters on every row and deflates
    at level 6: for these images that was a third of all the plotting instructions (callgrind),
    and its files are no smaller (the 1100 x 870 px estimate grid: 31 ms and 126 kB there,
    8.5 ms and 122 kB here). Plots are mostly flat colour, which deflate alone compresses well."""
    h, w, _ = rgba.shape
    opaque = bool(np.all(rgba[:, :, 3] == 255))
    pixels = rgba[:, :, :3] if opaque else rgba
    rows = np.empty((h, 1 + w * pixels.shape[2]), dtype=np.uint8)
    rows[:, 0] = 0  # filter type 0 (None) for every row
    rows[:, 1:].reshape(h, w, pixels.shape[2])[...] = pixels  # one copy, into the rows (a view)

    def chunk(tag: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data))

    header = struct.pack(">IIBBBBB", w, h, 8, 2 if opaque else 6, 0, 0, 0)  # 8 bits, RGB or RGBA
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IDAT", zlib.compress(rows.tobytes(), 1))
            + chunk(b"IEND", b""))
