"""What the serial line devices' codecs share, sans I/O: the line-by-line parser with its counters.

Both devices (the joystick sensor, the wrist DAQ) send `\\n`-terminated ASCII lines: data frames with
a 16-bit wrapping sequence number, interleaved with `OK` / `ERR <text>` replies. A subclass turns one
line into a frame, a reply or nothing (garbage, a bad checksum); this base splits the byte stream,
bounds an unterminated line, and counts frames and gaps in the sequence.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Generic, TypeVar

SEQ_MODULO = 1 << 16
MAX_PENDING_BYTES = 256  # a line longer than this is garbage: keep only its tail
KEEP_TAIL_BYTES = 64

ItemT = TypeVar("ItemT")


@dataclass
class StreamCounters:
    """What a parser has seen. A bad-checksum frame counts in `bad_checksum`, not in `garbage_bytes`."""

    frames: int = 0
    bad_checksum: int = 0
    seq_gaps: int = 0
    garbage_bytes: int = 0
    replies: int = 0


class LineParser(Generic[ItemT]):
    """Incremental parser of a device's byte stream: feed bytes, get its frames and replies in order."""

    def __init__(self) -> None:
        self.counters = StreamCounters()
        self._pending = bytearray()
        self._last_seq: int | None = None

    def reset_sequence(self) -> None:
        """Forget the last seq (after a flush or a reopen): the next frame starts a new run."""
        self._last_seq = None

    def feed(self, data: bytes) -> list[ItemT]:
        self._pending += data
        out: list[ItemT] = []
        start = 0
        while (end := self._pending.find(b"\n", start)) >= 0:
            item = self._parse_line(bytes(self._pending[start:end]))
            if item is not None:
                out.append(item)
            start = end + 1
        del self._pending[:start]
        if len(self._pending) > MAX_PENDING_BYTES:
            drop = len(self._pending) - KEEP_TAIL_BYTES
            self.counters.garbage_bytes += drop
            del self._pending[:drop]
        return out

    def _parse_line(self, line: bytes) -> ItemT | None:
        """`line` without its `\\n`; None for garbage (counted) and for a frame with a bad checksum."""
        raise NotImplementedError

    def _count_frame(self, seq: int) -> None:
        c = self.counters
        c.frames += 1
        if self._last_seq is not None and seq != (self._last_seq + 1) % SEQ_MODULO:
            c.seq_gaps += 1
        self._last_seq = seq
