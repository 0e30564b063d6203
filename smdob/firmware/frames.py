"""The firmware's frames (``firmware/firmware.h``): SYNC, type, length, payload, CRC-16.

The CRC is CRC-16/CCITT (polynomial 0x1021) from 0xFFFF, :func:`binascii.crc_hqx`.  Every
payload that carries reals starts with a slot the size of one real (flags or a count,
then padding), so the firmware reads the reals where they landed.
"""

from __future__ import annotations

import binascii
import struct

import numpy as np

SYNC = b"\xa5\x5a"
HELLO, CONFIG, STEP, CALIBRATE, REPLAY = b"H", b"C", b"S", b"K", b"R"
INFO, OUTPUT, ERROR, REPLAYED = b"I", b"O", b"E", b"P"
ERRORS = {1: "bad checksum", 2: "too long", 3: "unknown type", 4: "wrong length", 5: "not configured",
          6: "configuration out of limits", 7: "processor fault"}  # fmt: skip
MAX_M, MAX_D = 4, 8
CFG_PINNED, CFG_ESTIMATED, CFG_CAO_REN_IMPLICIT, CFG_ZERO_DRIFT = 1, 2, 4, 8
STEP_START, STEP_SET_ESTIMATE = 1, 2
OUTPUT_HEAD = 8  # an output frame's SysTick count (u32) and sequence number (u16), padded


class FrameError(Exception):
    """A frame the host cannot read, or an error frame from the firmware."""


def frame(kind: bytes, payload: bytes) -> bytes:
    head = kind + struct.pack("<H", len(payload))
    return SYNC + head + payload + struct.pack("<H", binascii.crc_hqx(head + payload, 0xFFFF))


def real_dtype(real_size: int) -> np.dtype:
    return np.dtype("<f4") if real_size == 4 else np.dtype("<f8")


def slot(value: int, real: np.dtype) -> bytes:
    """A leading u8 (or u32) padded to one real."""
    return struct.pack("<I", value).ljust(real.itemsize, b"\0")


class Reader:
    """Frames out of a byte stream (``read(n)`` returns at most n bytes, b"" at its end)."""

    def __init__(self, read):
        self.read, self.buf = read, bytearray()

    def _fill(self, n: int) -> None:
        while len(self.buf) < n:
            chunk = self.read(4096)
            if not chunk:
                raise FrameError("the firmware's serial line closed")
            self.buf += chunk

    def next(self) -> tuple[bytes, bytes]:
        """The next frame's (type, payload); raises :class:`FrameError` on a bad checksum."""
        while True:
            self._fill(2)
            at = self.buf.find(SYNC)
            if at < 0:
                del self.buf[: len(self.buf) - 1]
                continue
            del self.buf[:at]
            self._fill(5)
            (n,) = struct.unpack_from("<H", self.buf, 3)
            self._fill(7 + n)
            head, payload = bytes(self.buf[2:5]), bytes(self.buf[5 : 5 + n])
            (crc,) = struct.unpack_from("<H", self.buf, 5 + n)
            del self.buf[: 7 + n]
            if binascii.crc_hqx(head + payload, 0xFFFF) != crc:
                raise FrameError("a frame from the firmware with a bad checksum")
            return head[:1], payload


def error_text(payload: bytes) -> str:
    code, kind = payload[0], payload[1]
    (bad,) = struct.unpack_from("<I", payload, 2)
    what = ERRORS.get(code, f"error {code}")
    return f"the firmware refused a frame ({what}, type {chr(kind) if kind else '?'!r}; {bad} refused so far)"
