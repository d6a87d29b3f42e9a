"""The joystick sensor's serial protocol, sans I/O (docs/protocols.md, "Joystick sensor").

Sensor to host, interleaved on one line:
  frames   `J,<seq>,<fx>,<fy>*<cs>\\r\\n`  seq 0..65535 wrapping, fx/fy signed integers in 0.1 g,
           cs two hex digits (the sensor sends uppercase): XOR of every byte between `J` and `*`.
  replies  `OK\\r\\n` or `ERR <text>\\r\\n`, one for each host command.
Host to sensor: `RATE <hz>\\r\\n` (10..1000) and `TARE\\r\\n`.

`FrameParser` turns any byte stream into frames and replies: it resynchronises after garbage, drops
frames whose checksum is wrong and counts them, and counts gaps in `seq`. The server side (the
simulator, or a test double) uses `CommandSplitter` and `parse_host_command`.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from drivers.line_codec import SEQ_MODULO, LineParser

RATE_MIN_HZ = 10
RATE_MAX_HZ = 1000
RATE_DEFAULT_HZ = 100
UNITS_PER_G = 10  # fx, fy travel in 0.1 g
_MAX_UNITS = 999_999  # six digits

# A frame anywhere in a line as long as it ends the line: garbage before it is skipped.
_FRAME_RE = re.compile(rb"J(,(\d{1,5}),(-?\d{1,6}),(-?\d{1,6}))\*([0-9A-Fa-f]{2})$")
# A reply likewise ends its line; what comes before it on the line is garbage.
_REPLY_RE = re.compile(rb"(OK|ERR(?: ([\x20-\x7e]*))?)$")
_MAX_COMMAND_LINE = 128


@dataclass(frozen=True)
class Frame:
    seq: int
    fx_g: float
    fy_g: float


@dataclass(frozen=True)
class Reply:
    ok: bool
    text: str  # "" for OK; the message of an ERR


def checksum(body: bytes) -> int:
    """XOR of every byte of `body` (the bytes between `J` and `*`)."""
    value = 0
    for b in body:
        value ^= b
    return value


def _units(force_g: float, axis: str) -> int:
    units = round(force_g * UNITS_PER_G)
    if not -_MAX_UNITS <= units <= _MAX_UNITS:
        raise ValueError(f"{axis} = {force_g} g does not fit a frame (at most {_MAX_UNITS / UNITS_PER_G} g)")
    return units


def encode_frame(seq: int, fx_g: float, fy_g: float) -> bytes:
    """One frame; forces are rounded to the wire's 0.1 g."""
    if not 0 <= seq < SEQ_MODULO:
        raise ValueError(f"seq {seq} is not a 16-bit counter value (0..{SEQ_MODULO - 1})")
    body = b",%d,%d,%d" % (seq, _units(fx_g, "fx_g"), _units(fy_g, "fy_g"))
    return b"J%s*%02X\r\n" % (body, checksum(body))


def encode_rate(hz: int) -> bytes:
    return b"RATE %d\r\n" % hz


def encode_tare() -> bytes:
    return b"TARE\r\n"


def encode_ok() -> bytes:
    return b"OK\r\n"


def encode_err(text: str) -> bytes:
    clean = "".join(c if " " <= c <= "~" else "?" for c in text).strip() or "error"
    return b"ERR " + clean.encode("ascii") + b"\r\n"


class FrameParser(LineParser["Frame | Reply"]):
    """Incremental parser of the sensor's byte stream: feed bytes, get frames and replies."""

    def _parse_line(self, line: bytes) -> Frame | Reply | None:
        """`line` without its `\\n`. Returns None for garbage and for a frame with a bad checksum."""
        size = len(line) + 1
        body = line[:-1] if line.endswith(b"\r") else line
        match = _FRAME_RE.search(body)
        if match is None or int(match.group(2)) >= SEQ_MODULO:
            return self._parse_reply(body, size)
        self.counters.garbage_bytes += match.start()
        if checksum(match.group(1)) != int(match.group(5), 16):
            self.counters.bad_checksum += 1
            return None
        return self._accept(int(match.group(2)), int(match.group(3)), int(match.group(4)))

    def _parse_reply(self, body: bytes, size: int) -> Reply | None:
        """A line that holds no frame: a reply if one ends it, else garbage (`size` bytes)."""
        match = _REPLY_RE.search(body)
        if match is None:
            self.counters.garbage_bytes += size
            return None
        self.counters.garbage_bytes += match.start()
        self.counters.replies += 1
        if match.group(1) == b"OK":
            return Reply(True, "")
        return Reply(False, (match.group(2) or b"").decode("ascii").strip())

    def _accept(self, seq: int, fx: int, fy: int) -> Frame:
        self._count_frame(seq)
        return Frame(seq, fx / UNITS_PER_G, fy / UNITS_PER_G)


# -- the sensor's side: host commands ----------------------------------------------------------------


@dataclass(frozen=True)
class HostCommand:
    name: str  # "RATE" | "TARE"
    rate_hz: int | None = None


class HostCommandError(ValueError):
    """A host command the sensor refuses; the message goes back as `ERR <message>`."""


def parse_host_command(line: bytes) -> HostCommand:
    """One command line, without its line end. Commands are case-insensitive."""
    try:
        words = line.decode("ascii").split()
    except UnicodeDecodeError:
        raise HostCommandError("not ASCII") from None
    if not words:
        raise HostCommandError("empty command")
    name = words[0].upper()
    if name == "TARE":
        if len(words) != 1:
            raise HostCommandError("TARE takes no argument")
        return HostCommand("TARE")
    if name == "RATE":
        if len(words) != 2 or not re.fullmatch(r"\d{1,7}", words[1]):
            raise HostCommandError(f"RATE takes one integer, {RATE_MIN_HZ}..{RATE_MAX_HZ} Hz")
        hz = int(words[1])
        if not RATE_MIN_HZ <= hz <= RATE_MAX_HZ:
            raise HostCommandError(f"rate {hz} Hz not in {RATE_MIN_HZ}..{RATE_MAX_HZ}")
        return HostCommand("RATE", hz)
    raise HostCommandError(f"unknown command {words[0][:20]!r}")


class CommandSplitter:
    """Splits the host's byte stream into command lines (`\\r\\n` or `\\n`).

    A line longer than 128 bytes comes out as None, once, when its end arrives (the sensor answers it
    with an ERR); its bytes are not kept.
    """

    def __init__(self) -> None:
        self._pending = bytearray()
        self._overflow = False

    def feed(self, data: bytes) -> list[bytes | None]:
        self._pending += data
        lines: list[bytes | None] = []
        while (end := self._pending.find(b"\n")) >= 0:
            line = bytes(self._pending[:end]).rstrip(b"\r")
            del self._pending[: end + 1]
            lines.append(None if self._overflow or len(line) > _MAX_COMMAND_LINE else line)
            self._overflow = False
        if len(self._pending) > _MAX_COMMAND_LINE:
            self._pending.clear()
            self._overflow = True
        return lines
