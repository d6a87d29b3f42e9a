"""The wrist DAQ's serial protocol, sans I/O (docs/protocols.md, "Wrist DAQ").

The same conventions as the joystick sensor's line (drivers/joystick_codec.py), whose pieces it reuses:

DAQ to host, interleaved on one line:
  outputs  `W,<seq>,<v1>,<v2>*<cs>\\r\\n`  seq 0..65535 wrapping; v1, v2 the chip sensors S1 (bending)
           and S2 (twisting) as unsigned integers in 0.1 mV (0..50000 for 0-5 V); cs two hex digits
           (sent uppercase): XOR of every byte between `W` and `*`. Each output is the mean of `AVG`
           consecutive raw readings (3 by default, as in seed 001).
  replies  `OK\\r\\n` or `ERR <text>\\r\\n`, one for each host command.
Host to DAQ: `RATE <hz>\\r\\n` (outputs per second, 10..1000), `AVG <n>\\r\\n` (raw readings per
output, 1..16) and `SYNC\\r\\n`, which changes nothing: its `OK` is a mark in the stream, since every
output after it on the line was taken after the DAQ read the command.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from drivers.joystick_codec import (
    CommandSplitter,
    HostCommandError,
    Reply,
    checksum,
    encode_err,
    encode_ok,
)
from drivers.line_codec import SEQ_MODULO, LineParser

__all__ = [
    "AVG_DEFAULT",
    "AVG_MAX",
    "AVG_MIN",
    "CommandSplitter",
    "DaqCommand",
    "HostCommandError",
    "OutputParser",
    "RATE_DEFAULT_HZ",
    "RATE_MAX_HZ",
    "RATE_MIN_HZ",
    "Reply",
    "WristOutput",
    "encode_avg",
    "encode_err",
    "encode_ok",
    "encode_output",
    "encode_rate",
    "encode_sync",
    "parse_daq_command",
]

RATE_MIN_HZ = 10
RATE_MAX_HZ = 1000
RATE_DEFAULT_HZ = 100
AVG_MIN = 1
AVG_MAX = 16
AVG_DEFAULT = 3
UNITS_PER_V = 10_000  # 0.1 mV
MAX_UNITS = 50_000  # 5 V

_OUTPUT_RE = re.compile(rb"W(,(\d{1,5}),(\d{1,5}),(\d{1,5}))\*([0-9A-Fa-f]{2})$")
_ERR_RE = re.compile(rb"ERR(?: ([\x20-\x7e]*))?")


@dataclass(frozen=True)
class WristOutput:
    seq: int
    v1_v: float
    v2_v: float


def _units(v: float, channel: str) -> int:
    units = round(v * UNITS_PER_V)
    if not 0 <= units <= MAX_UNITS:
        raise ValueError(f"{channel} = {v} V is outside the DAQ's 0-5 V")
    return units


def encode_output(seq: int, v1_v: float, v2_v: float) -> bytes:
    """One output line; voltages are rounded to the wire's 0.1 mV."""
    if not 0 <= seq < SEQ_MODULO:
        raise ValueError(f"seq {seq} is not a 16-bit counter value (0..{SEQ_MODULO - 1})")
    body = b",%d,%d,%d" % (seq, _units(v1_v, "v1"), _units(v2_v, "v2"))
    return b"W%s*%02X\r\n" % (body, checksum(body))


def encode_rate(hz: int) -> bytes:
    return b"RATE %d\r\n" % hz


def encode_avg(n: int) -> bytes:
    return b"AVG %d\r\n" % n


def encode_sync() -> bytes:
    return b"SYNC\r\n"


class OutputParser(LineParser["WristOutput | Reply"]):
    """Incremental parser of the DAQ's byte stream: feed bytes, get outputs and replies.

    It resynchronises after garbage, drops outputs with a wrong checksum (counted in `bad_checksum`)
    and counts gaps in `seq`.
    """

    def _parse_line(self, line: bytes) -> WristOutput | Reply | None:
        size = len(line) + 1
        body = line[:-1] if line.endswith(b"\r") else line
        if body == b"OK":
            self.counters.replies += 1
            return Reply(True, "")
        err = _ERR_RE.fullmatch(body)
        if err is not None:
            self.counters.replies += 1
            return Reply(False, (err.group(1) or b"").decode("ascii").strip())
        match = _OUTPUT_RE.search(body)
        if match is None or int(match.group(2)) >= SEQ_MODULO:
            self.counters.garbage_bytes += size
            return None
        self.counters.garbage_bytes += match.start()
        if checksum(match.group(1)) != int(match.group(5), 16):
            self.counters.bad_checksum += 1
            return None
        v1, v2 = int(match.group(3)), int(match.group(4))
        if v1 > MAX_UNITS or v2 > MAX_UNITS:
            self.counters.garbage_bytes += size - match.start()
            return None
        seq = int(match.group(2))
        self._count_frame(seq)
        return WristOutput(seq, v1 / UNITS_PER_V, v2 / UNITS_PER_V)


# -- the DAQ's side: host commands ---------------------------------------------------------------------
@dataclass(frozen=True)
class DaqCommand:
    name: str  # "RATE" | "AVG" | "SYNC"
    value: int  # 0 for SYNC


def parse_daq_command(line: bytes) -> DaqCommand:
    """One command line, without its line end; case-insensitive. HostCommandError says what is wrong."""
    try:
        words = line.decode("ascii").split()
    except UnicodeDecodeError:
        raise HostCommandError("not ASCII") from None
    if not words:
        raise HostCommandError("empty command")
    name = words[0].upper()
    if name == "SYNC":
        if len(words) != 1:
            raise HostCommandError("SYNC takes no argument")
        return DaqCommand(name, 0)
    limits = {"RATE": (RATE_MIN_HZ, RATE_MAX_HZ, "Hz"), "AVG": (AVG_MIN, AVG_MAX, "readings")}
    if name not in limits:
        raise HostCommandError(f"unknown command {words[0][:20]!r}")
    lo, hi, unit = limits[name]
    if len(words) != 2 or not re.fullmatch(r"\d{1,7}", words[1]):
        raise HostCommandError(f"{name} takes one integer, {lo}..{hi} {unit}")
    value = int(words[1])
    if not lo <= value <= hi:
        raise HostCommandError(f"{name.lower()} {value} not in {lo}..{hi} {unit}")
    return DaqCommand(name, value)
