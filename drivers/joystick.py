"""The joystick force sensor's driver (drivers/serial_line.py does the line, the reader and the
commands): frames of fx, fy in grams; RATE and TARE.

    async with JoystickClient("/dev/ttyUSB0") as js:
        reading = await js.read()
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from drivers.capture import SessionRecorder
from drivers.errors import JoystickError
from drivers.joystick_codec import Frame, FrameParser, encode_rate, encode_tare
from drivers.serial_line import SerialLineClient, check_int_rate


@dataclass(frozen=True)
class JoystickReading:
    seq: int
    fx_g: float
    fy_g: float
    t_host_s: float  # loop.time() when the bytes of this frame arrived


@dataclass(frozen=True)
class JoystickStats:
    frames: int  # good frames received
    bad_checksum: int  # frames dropped for a wrong checksum
    seq_gaps: int  # discontinuities in seq (a lost or dropped frame makes one)
    garbage_bytes: int  # bytes that were neither a frame nor a reply


class JoystickClient(SerialLineClient[JoystickReading]):
    """`async with JoystickClient(url) as js: reading = await js.read()`."""

    device = "the joystick"
    refuser = "the sensor"
    capture_name = "joystick"
    refused_error = JoystickError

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
        super().__init__(url, FrameParser(), baudrate=baudrate, frame_timeout_s=frame_timeout_s,
                         reply_timeout_s=reply_timeout_s, open_timeout_s=open_timeout_s,
                         queue_frames=queue_frames, capture=capture)

    def _reading(self, item: Any, t_host_s: float) -> JoystickReading | None:
        if isinstance(item, Frame):
            return JoystickReading(item.seq, item.fx_g, item.fy_g, t_host_s)
        return None

    @property
    def stats(self) -> JoystickStats:
        c = self._parser.counters
        return JoystickStats(c.frames, c.bad_checksum, c.seq_gaps, c.garbage_bytes)

    async def set_rate(self, hz: int) -> None:
        await self._command(encode_rate(check_int_rate(hz)), f"RATE {hz}")

    async def tare(self) -> None:
        """Zero the sensor; the sensor refuses (JoystickError) while the stick is in contact."""
        await self._command(encode_tare(), "TARE")
