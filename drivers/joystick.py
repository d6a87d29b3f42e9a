"""The joystick force sensor's driver (drivers/serial_line.py does the line, the reader and the
commands): frames of fx, fy in grams; RATE and TARE.

    async with JoystickClient("/dev/ttyUSB0") as js:
        reading = await js.read()
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from drivers.errors import JoystickError
from drivers.joystick_codec import Frame, FrameParser, encode_rate, encode_tare
from drivers.serial_line import LineStats, SerialLineClient, check_int_rate


@dataclass(frozen=True)
class JoystickReading:
    seq: int
    fx_g: float
    fy_g: float
    t_host_s: float  # loop.time() when the bytes of this frame arrived


JoystickStats = LineStats  # frames, bad_checksum, seq_gaps, garbage_bytes


class JoystickClient(SerialLineClient[JoystickReading]):
    """`async with JoystickClient(url) as js: reading = await js.read()`."""

    device = "the joystick"
    refuser = "the sensor"
    capture_name = "joystick"
    parser_factory = FrameParser
    refused_error = JoystickError

    def _reading(self, item: Any, t_host_s: float) -> JoystickReading | None:
        if isinstance(item, Frame):
            return JoystickReading(item.seq, item.fx_g, item.fy_g, t_host_s)
        return None

    async def set_rate(self, hz: int) -> None:
        await self._command(encode_rate(check_int_rate(hz)), f"RATE {hz}")

    async def tare(self) -> None:
        """Zero the sensor; the sensor refuses (JoystickError) while the stick is in contact."""
        await self._command(encode_tare(), "TARE")
