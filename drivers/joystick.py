"""The joystick force sensor's driver (drivers/serial_line.py does the line, the reader and the
commands): frames of fx, fy in grams; RATE and TARE.

    async with JoystickClient("/dev/ttyUSB0") as js:
        reading = await js.read()
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from drivers.errors import JoystickError
from drivers.frame_times import FrameTimes
from drivers.joystick_codec import Frame, FrameParser, encode_rate, encode_tare
from drivers.serial_line import LineStats, SerialLineClient, check_int_rate


@dataclass(frozen=True)
class JoystickReading:
    seq: int
    fx_g: float
    fy_g: float
    t_host_s: float  # loop.time() when the bytes of this frame arrived
    t_taken_s: float  # loop.time() the sensor took it: drivers.frame_times over every frame of the line


JoystickStats = LineStats  # frames, bad_checksum, seq_gaps, garbage_bytes


class JoystickClient(SerialLineClient[JoystickReading]):
    """`async with JoystickClient(url) as js: reading = await js.read()`."""

    device = "the joystick"
    refuser = "the sensor"
    capture_name = "joystick"
    parser_factory = FrameParser
    refused_error = JoystickError

    frame_times: FrameTimes | None = None  # per client, made on its first frame

    def _reading(self, item: Any, t_host_s: float) -> JoystickReading | None:
        if isinstance(item, Frame):
            if self.frame_times is None:
                self.frame_times = FrameTimes()
            taken = self.frame_times.taken_at(item.seq, t_host_s)
            return JoystickReading(item.seq, item.fx_g, item.fy_g, t_host_s, taken)
        return None

    async def set_rate(self, hz: int) -> None:
        await self._command(encode_rate(check_int_rate(hz)), f"RATE {hz}")
        if self.frame_times is not None:
            self.frame_times.reset()  # a new period

    async def tare(self) -> None:
        """Zero the sensor; the sensor refuses (JoystickError) while the stick is in contact."""
        await self._command(encode_tare(), "TARE")
