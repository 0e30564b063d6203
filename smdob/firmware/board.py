"""The emulated board: QEMU's ``mps2-an386`` (a Cortex-M4F) running the firmware, its UART0
on a TCP connection to this process, one frame in flight at a time (a window of one:
writing ahead stalls the emulated UART)."""

from __future__ import annotations

import dataclasses
import socket
import struct
import subprocess
import tempfile

import numpy as np

from . import frames
from .build import Image, tool

# -icount shift=0: one emulated instruction is 1 ns of the board's virtual time, so SysTick
# counts instructions (at the board's clock: instructions_per_tick of them a count)
QEMU = ["-machine", "mps2-an386", "-nographic", "-monitor", "none"]
ICOUNT = ["-icount", "shift=0"]
RECORDS_AT = 0x21000000  # the board's PSRAM: step records the emulator's loader puts there


@dataclasses.dataclass
class Info:
    real_size: int
    params_size: int
    frames: int
    bad: int
    steps: int
    stack_used: int
    calibration: int


@dataclasses.dataclass
class Replayed:
    count: int
    ticks_min: int
    ticks_max: int
    ticks_total: int
    hashes: list[int]  # FNV-1a of each block's outputs (:func:`fnv1a_blocks`)


def fnv1a_blocks(outputs: np.ndarray, block: int) -> list[int]:
    """The firmware's hashes of a replay: FNV-1a over each block of steps' output bytes."""
    hashes = []
    for lo in range(0, outputs.shape[0], block):
        h = 2166136261
        for byte in outputs[lo : lo + block].tobytes():
            h = ((h ^ byte) * 16777619) & 0xFFFFFFFF
        hashes.append(h)
    return hashes


class Board:
    """The firmware under QEMU: :meth:`request` sends one frame and returns the reply."""

    def __init__(self, image: Image, timeout_s: float = 10.0, count: bool = True, records: bytes | None = None):
        """``count``: instructions counted (``-icount``, slower); ``records``: bytes put at
        :data:`RECORDS_AT` before the firmware starts (for :meth:`replay`)."""
        self.image = image
        extra = list(ICOUNT) if count else []
        self._records_file = None
        if records is not None:
            self._records_file = tempfile.NamedTemporaryFile(prefix="smdob-records-", suffix=".bin")
            self._records_file.write(records)
            self._records_file.flush()
            extra += ["-device", f"loader,file={self._records_file.name},addr={RECORDS_AT:#x},force-raw=on"]
        listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        listener.bind(("127.0.0.1", 0))
        listener.listen(1)
        listener.settimeout(timeout_s)
        port = listener.getsockname()[1]
        serial = f"tcp:127.0.0.1:{port},nodelay=on"
        self.proc = subprocess.Popen(
            [tool("qemu-system-arm"), *QEMU, *extra, "-serial", serial, "-kernel", str(image.elf)],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
        )
        try:
            self.sock, _ = listener.accept()
        except OSError:
            self.close()
            err = self.proc.stderr.read().decode(errors="replace").strip() if self.proc.stderr else ""
            raise RuntimeError(f"QEMU did not open the firmware's serial line: {err or 'timed out'}") from None
        finally:
            listener.close()
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.sock.settimeout(timeout_s)
        self.reader = frames.Reader(self.sock.recv)
        self.info = self.hello()
        self.real = frames.real_dtype(self.info.real_size)

    def send(self, data: bytes) -> None:
        self.sock.sendall(data)

    def reply(self) -> tuple[bytes, bytes]:
        return self.reader.next()

    def request(self, kind: bytes, payload: bytes, expect: bytes) -> bytes:
        """Send a frame, return the payload of the reply of type ``expect``; an error frame
        raises :class:`frames.FrameError`."""
        self.send(frames.frame(kind, payload))
        got, reply = self.reply()
        if got == frames.ERROR:
            raise frames.FrameError(frames.error_text(reply))
        if got != expect:
            raise frames.FrameError(f"expected a {expect!r} frame from the firmware, got {got!r}")
        return reply

    def hello(self) -> Info:
        return Info(*struct.unpack("<7I", self.request(frames.HELLO, b"", frames.INFO)))

    def instructions_per_tick(self, loops: int = 200_000) -> float:
        """Instructions a SysTick count, from a loop of 2 n + 2 instructions."""
        payload = self.request(frames.CALIBRATE, struct.pack("<I", loops), frames.INFO)
        ticks = Info(*struct.unpack("<7I", payload)).calibration
        return (2 * loops + 2) / ticks

    def replay(self, count: int, stride: int, block: int) -> Replayed:
        """Step ``count`` records of ``stride`` bytes put at :data:`RECORDS_AT`."""
        payload = self.request(frames.REPLAY, struct.pack("<4I", RECORDS_AT, count, stride, block), frames.REPLAYED)
        n, lo, hi, total_lo, total_hi = struct.unpack_from("<5I", payload)
        hashes = list(struct.unpack_from(f"<{(len(payload) - 20) // 4}I", payload, 20))
        return Replayed(n, lo, hi, total_lo | (total_hi << 32), hashes)

    def close(self) -> None:
        sock = getattr(self, "sock", None)
        if sock is not None:
            sock.close()
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait()
        if self.proc.stderr:
            self.proc.stderr.close()
        if self._records_file is not None:
            self._records_file.close()

    def __enter__(self) -> Board:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def reals(payload: bytes, real: np.dtype, offset: int = 0) -> np.ndarray:
    return np.frombuffer(payload, dtype=real, offset=offset)
