"""The emulated board: QEMU's ``mps2-an386`` (a Cortex-M4F) running the firmware, one frame
in flight at a time, over one of its two links: UART0 on a TCP connection to this process
(``uart``: the emulated UART takes a byte at a time), or its LAN9118 Ethernet controller,
each packet a UDP datagram on loopback (``ethernet``: a frame a packet)."""

from __future__ import annotations

import dataclasses
import shutil
import socket
import struct
import subprocess
import tempfile
import time

import numpy as np

from . import frames
from .build import Image, tool

# -icount shift=0: one emulated instruction is 1 ns of the board's virtual time, so SysTick
# counts instructions (at the board's clock: instructions_per_tick of them a count)
QEMU = ["-machine", "mps2-an386", "-nographic", "-monitor", "none"]
ICOUNT = ["-icount", "shift=0"]
RECORDS_AT = 0x21000000  # the board's PSRAM: step records the emulator's loader puts there
LINKS = ("uart", "ethernet")
BOARD_MAC, HOST_MAC = bytes.fromhex("02 00 00 5a 4d 01"), bytes.fromhex("02 00 00 5a 4d 02")
ETHERTYPE = b"\x88\xb5"  # IEEE 802 local experimental


@dataclasses.dataclass
class Info:
    real_size: int
    params_size: int
    frames: int
    bad: int
    steps: int
    stack_used: int
    calibration: int
    token: int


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

    def __init__(
        self, image: Image, timeout_s: float = 10.0, count: bool = True, records: bytes | None = None, link="uart"
    ):
        """``count``: instructions counted (``-icount``, slower); ``records``: bytes put at
        :data:`RECORDS_AT` before the firmware starts (for :meth:`replay`); ``link``: one
        of :data:`LINKS`."""
        if link not in LINKS:
            raise ValueError(f"link {link!r}: expected one of {', '.join(LINKS)}")
        self.image, self.link, self.sock = image, link, None
        extra = list(ICOUNT) if count else []
        self._records_file = None
        if records is not None:
            self._records_file = tempfile.NamedTemporaryFile(prefix="smdob-records-", suffix=".bin")
            self._records_file.write(records)
            self._records_file.flush()
            extra += ["-device", f"loader,file={self._records_file.name},addr={RECORDS_AT:#x},force-raw=on"]
        try:
            if link == "uart":
                self._open_uart(extra, timeout_s)
            else:
                self._open_ethernet(extra, timeout_s)
            self.info = self.hello()
        except BaseException:
            self.close()
            raise
        self.real = frames.real_dtype(self.info.real_size)

    def _qemu(self, extra: list[str]) -> None:
        # the emulator dies with this process (setpriv, from util-linux, sets its parent-death
        # signal): a controller process killed by its launcher leaves no board running
        guard = ["setpriv", "--pdeathsig", "KILL"] if shutil.which("setpriv") else []
        # its messages to a file, not a pipe nobody reads during a run, which would fill and stop it
        self._stderr = tempfile.TemporaryFile(prefix="smdob-qemu-")
        self.proc = subprocess.Popen(
            [*guard, tool("qemu-system-arm"), *QEMU, *extra, "-kernel", str(self.image.elf)],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=self._stderr,
        )

    def _failed(self, what: str) -> RuntimeError:
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait()
        self._stderr.seek(0)
        err = self._stderr.read().decode(errors="replace").strip()
        self.close()
        return RuntimeError(f"QEMU did not open the firmware's {what}: {err or 'timed out'}")

    def _open_uart(self, extra: list[str], timeout_s: float) -> None:
        listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        listener.bind(("127.0.0.1", 0))
        listener.listen(1)
        listener.settimeout(timeout_s)
        port = listener.getsockname()[1]
        try:
            self._qemu([*extra, "-serial", f"tcp:127.0.0.1:{port},nodelay=on"])
            try:
                self.sock, _ = listener.accept()
            except OSError:
                raise self._failed("serial line") from None
        finally:
            listener.close()
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.sock.settimeout(timeout_s)
        self.reader = frames.Reader(self.sock.recv)

    def _open_ethernet(self, extra: list[str], timeout_s: float) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # a free port for QEMU's end
        probe.bind(("127.0.0.1", 0))
        self._board_addr = probe.getsockname()
        probe.close()
        host_port = self.sock.getsockname()[1]
        nic = f"socket,model=lan9118,udp=127.0.0.1:{host_port},localaddr=127.0.0.1:{self._board_addr[1]}"
        self._qemu([*extra, "-serial", "null", "-nic", nic])
        self.reader = frames.Reader(self._packet)
        self.sock.settimeout(0.05)  # the board's controller is on once its first reply comes
        deadline, token = time.monotonic() + timeout_s, 0
        while True:  # hellos until one is answered; the answers to earlier ones come before it
            token += 1
            self.send(frames.frame(frames.HELLO, struct.pack("<I", token)))
            try:
                while True:
                    kind, payload = self.reply()
                    if kind == frames.INFO and struct.unpack_from("<I", payload, 28)[0] == token:
                        break
                break
            except TimeoutError:
                if time.monotonic() > deadline or self.proc.poll() is not None:
                    raise self._failed("Ethernet link") from None
        self.sock.settimeout(timeout_s)

    def _packet(self, n: int) -> bytes:
        """The next packet of the firmware's EtherType (others on the link are skipped: an empty
        read would mean the link closed)."""
        while True:
            data = self.sock.recv(2048)
            if data[12:14] == ETHERTYPE and len(data) > 14:
                return data[14:]

    def send(self, data: bytes) -> None:
        if self.link == "uart":
            self.sock.sendall(data)
        else:  # one frame a packet
            self.sock.sendto(BOARD_MAC + HOST_MAC + ETHERTYPE + data, self._board_addr)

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
        return Info(*struct.unpack("<8I", self.request(frames.HELLO, b"", frames.INFO)))

    def instructions_per_tick(self, loops: int = 200_000) -> float:
        """Instructions a SysTick count, from a loop of 2 n + 2 instructions."""
        payload = self.request(frames.CALIBRATE, struct.pack("<I", loops), frames.INFO)
        ticks = Info(*struct.unpack("<8I", payload)).calibration
        return (2 * loops + 2) / ticks

    def replay(self, count: int, stride: int, block: int) -> Replayed:
        """Step ``count`` records of ``stride`` bytes put at :data:`RECORDS_AT`."""
        payload = self.request(frames.REPLAY, struct.pack("<4I", RECORDS_AT, count, stride, block), frames.REPLAYED)
        n, lo, hi, total_lo, total_hi = struct.unpack_from("<5I", payload)
        hashes = list(struct.unpack_from(f"<{(len(payload) - 20) // 4}I", payload, 20))
        return Replayed(n, lo, hi, total_lo | (total_hi << 32), hashes)

    def close(self) -> None:
        if self.sock is not None:
            self.sock.close()
        if self._records_file is not None:
            self._records_file.close()
        proc = getattr(self, "proc", None)
        if proc is not None:
            if proc.poll() is None:
                proc.kill()
            proc.wait()
        if getattr(self, "_stderr", None) is not None:
            self._stderr.close()

    def __enter__(self) -> Board:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def reals(payload: bytes, real: np.dtype, offset: int = 0) -> np.ndarray:
    return np.frombuffer(payload, dtype=real, offset=offset)
