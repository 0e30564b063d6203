"""Append-only recording of a run: msgpack frames ``[key, arrival_ns, payload]``.

Written by the recorder as samples arrive and flushed every few tens of
milliseconds, so that a recorder stopped at any moment leaves a readable file: the
reader stops cleanly at a truncated last frame.
"""

from __future__ import annotations

import msgpack


class RecordingWriter:
    def __init__(self, path):
        self._fh = open(path, "wb")  # a recording holds one run, never an earlier one
        self._packer = msgpack.Packer(use_bin_type=True)
        self.frames = 0

    def write(self, key: str, arrival_ns: int, payload: bytes) -> None:
        self._fh.write(self._packer.pack([key, arrival_ns, payload]))
        self.frames += 1

    def flush(self) -> None:
        self._fh.flush()

    def close(self) -> None:
        self._fh.flush()
        self._fh.close()


def read_recording(path):
    """Yield ``(key, arrival_ns, payload)`` frames; a truncated or garbled tail ends the file."""
    with open(path, "rb") as fh:
        unpacker = msgpack.Unpacker(fh, raw=False, max_bin_len=1 << 20)
        while True:
            try:
                frame = unpacker.unpack()
            except msgpack.OutOfData:
                return
            except Exception:
                return
            if (
                isinstance(frame, list)
                and len(frame) == 3
                and isinstance(frame[0], str)
                and isinstance(frame[1], int)
                and isinstance(frame[2], bytes)
            ):
                yield frame[0], frame[1], frame[2]
