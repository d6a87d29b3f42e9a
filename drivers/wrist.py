"""The wrist DAQ's driver (two chip-sensor channels; drivers/serial_line.py does the line, the reader
and the commands): outputs of S1 and S2 in volts; RATE and AVG.

    async with WristClient("/dev/ttyUSB1") as daq:
        reading = await daq.read()
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from drivers.errors import DeviceError, ProtocolError
from drivers.serial_line import LineStats, SerialLineClient, check_int_rate
from drivers.wrist_codec import AVG_MAX, AVG_MIN, OutputParser, WristOutput, encode_avg, encode_rate


class DaqError(DeviceError):
    """The DAQ answered ERR to RATE or AVG."""


@dataclass(frozen=True)
class WristReading:
    seq: int
    v1_v: float  # S1, bending
    v2_v: float  # S2, twisting
    t_host_s: float  # loop.time() when the bytes of this output arrived


WristStats = LineStats  # frames, bad_checksum, seq_gaps, garbage_bytes


class WristClient(SerialLineClient[WristReading]):
    """`async with WristClient(url) as daq: reading = await daq.read()`."""

    device = "the wrist DAQ"
    frame_noun = "output"
    refuser = "the wrist DAQ"
    capture_name = "wrist"
    parser_factory = OutputParser
    refused_error = DaqError

    @property
    def port_label(self) -> str:
        return f"the wrist DAQ's port {self.url}"

    def _reading(self, item: Any, t_host_s: float) -> WristReading | None:
        if isinstance(item, WristOutput):
            return WristReading(item.seq, item.v1_v, item.v2_v, t_host_s)
        return None

    async def set_rate(self, hz: int) -> None:
        await self._command(encode_rate(check_int_rate(hz)), f"RATE {hz}")

    async def set_average(self, readings: int) -> None:
        """Raw readings averaged into each output (seed 001: three)."""
        if isinstance(readings, bool) or not isinstance(readings, int) or not AVG_MIN <= readings <= AVG_MAX:
            raise ValueError(f"readings per output must be an integer in {AVG_MIN}..{AVG_MAX}, not {readings!r}")
        await self._command(encode_avg(readings), f"AVG {readings}")


__all__ = ["DaqError", "ProtocolError", "WristClient", "WristReading", "WristStats"]
