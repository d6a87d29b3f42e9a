"""The wrist DAQ's driver (two chip-sensor channels; drivers/serial_line.py does the line, the reader
and the commands): outputs of S1 and S2 in volts; RATE and AVG.

    async with WristClient("/dev/ttyUSB1") as daq:
        reading = await daq.read()
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from drivers.capture import SessionRecorder
from drivers.errors import DeviceError, ProtocolError
from drivers.serial_line import SerialLineClient, check_int_rate
from drivers.wrist_codec import AVG_MAX, AVG_MIN, OutputParser, WristOutput, encode_avg, encode_rate


class DaqError(DeviceError):
    """The DAQ answered ERR to RATE or AVG."""


@dataclass(frozen=True)
class WristReading:
    seq: int
    v1_v: float  # S1, bending
    v2_v: float  # S2, twisting
    t_host_s: float  # loop.time() when the bytes of this output arrived


@dataclass(frozen=True)
class WristStats:
    frames: int
    bad_checksum: int
    seq_gaps: int
    garbage_bytes: int


class WristClient(SerialLineClient[WristReading]):
    """`async with WristClient(url) as daq: reading = await daq.read()`."""

    device = "the wrist DAQ"
    frame_noun = "output"
    refuser = "the wrist DAQ"
    capture_name = "wrist"
    refused_error = DaqError

    def __init__(
        self,
        url: str,
        *,
        baudrate: int = 115200,
        frame_timeout_s: float = 0.5,
        reply_timeout_s: float = 1.0,
        open_timeout_s: float = 2.0,
        queue_frames: int = 32,
        capture: SessionRecorder | None = None,
    ) -> None:
        super().__init__(url, OutputParser(), baudrate=baudrate, frame_timeout_s=frame_timeout_s,
                         reply_timeout_s=reply_timeout_s, open_timeout_s=open_timeout_s,
                         queue_frames=queue_frames, capture=capture)

    @property
    def port_label(self) -> str:
        return f"the wrist DAQ's port {self.url}"

    def _reading(self, item: Any, t_host_s: float) -> WristReading | None:
        if isinstance(item, WristOutput):
            return WristReading(item.seq, item.v1_v, item.v2_v, t_host_s)
        return None

    @property
    def stats(self) -> WristStats:
        c = self._parser.counters
        return WristStats(c.frames, c.bad_checksum, c.seq_gaps, c.garbage_bytes)

    async def set_rate(self, hz: int) -> None:
        await self._command(encode_rate(check_int_rate(hz)), f"RATE {hz}")

    async def set_average(self, readings: int) -> None:
        """Raw readings averaged into each output (seed 001: three)."""
        if isinstance(readings, bool) or not isinstance(readings, int) or not AVG_MIN <= readings <= AVG_MAX:
            raise ValueError(f"readings per output must be an integer in {AVG_MIN}..{AVG_MAX}, not {readings!r}")
        await self._command(encode_avg(readings), f"AVG {readings}")


__all__ = ["DaqError", "ProtocolError", "WristClient", "WristReading", "WristStats"]
