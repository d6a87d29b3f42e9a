"""The simulated wrist DAQ on a pseudo-terminal, speaking the protocol of drivers/wrist_codec.

The pty plumbing (raw mode, the wall-rate cap, the backlog of unread outputs, the optional symlink,
pause/inject for faults) is the joystick server's, reused; this server only changes what goes on the
line, `W,<seq>,<v1>,<v2>*<cs>` outputs of the world's wrist at `rate_hz` in world time, and which
commands it answers (RATE, AVG, SYNC; SYNC's OK goes out in order after the outputs already sent).

    async with SimCell(part=..., adept_port=0) as cell, daq_on(cell) as daq:
        async with WristClient(daq.device_path) as wrist, AdeptClient(*cell.adept_address) as robot:
            ...
"""

from __future__ import annotations

import contextlib
from collections.abc import AsyncIterator
from pathlib import Path

from drivers.sim.cell import SimCell
from drivers.sim.clock import SimClock
from drivers.sim.serial_server import SerialSensorServer
from drivers.sim.world import World
from drivers.sim.wrist import WristConfig, mount_wrist
from drivers.wrist_codec import HostCommandError, encode_err, encode_ok, encode_output, parse_daq_command


class DaqServer(SerialSensorServer):
    """The wrist's two channels on a pty; the world must have a wrist mounted."""

    def __init__(
        self, world: World, clock: SimClock, *, rate_hz: float | None = None, link_path: str | Path | None = None
    ) -> None:
        if world.wrist is None:
            raise ValueError("the world has no wrist: mount one with drivers.sim.wrist.mount_wrist(world)")
        super().__init__(world, clock, rate_hz=world.wrist.cfg.rate_hz if rate_hz is None else rate_hz,
                         link_path=link_path)

    def _lose_frames(self, n: int) -> None:
        return None  # the jaw's procedures pair outputs by SYNC, not by seq: no gap needed

    def _emit_frame(self, t_s: float) -> None:
        world = self._world
        world.advance(max(t_s, world.t_s))
        out = world.sample_wrist()
        self._send(encode_output(out.seq, out.v1_v, out.v2_v), droppable=True)
        self.frames_sent += 1

    def _answer(self, line: bytes | None) -> None:
        if line is not None and not line.strip():
            return
        self.commands += 1
        try:
            if line is None:
                raise HostCommandError("line too long")
            command = parse_daq_command(line)
            if command.name == "RATE":
                self.rate_hz = float(command.value)
            elif command.name == "AVG":
                wrist = self._world.wrist
                assert wrist is not None
                wrist.cfg = wrist.cfg.model_copy(update={"readings_per_output": command.value})
        except HostCommandError as exc:
            self._send(encode_err(str(exc)), droppable=False)
            return
        self._send(encode_ok(), droppable=False)


def attach_daq(cell: SimCell, config: WristConfig | None = None, *, link_path: str | Path | None = None) -> DaqServer:
    """Mount the wrist on a running cell's world and put its DAQ on a new pty (call `start()` next)."""
    if not cell.running:
        raise RuntimeError("start the SimCell before attaching the wrist DAQ to it")
    world = cell.world
    if world.wrist is None or config is not None:
        mount_wrist(world, config)
    return DaqServer(world, cell.clock, link_path=link_path)


@contextlib.asynccontextmanager
async def daq_on(
    cell: SimCell, config: WristConfig | None = None, *, link_path: str | Path | None = None
) -> AsyncIterator[DaqServer]:
    """The wrist DAQ of a running SimCell, for as long as the block lasts."""
    server = attach_daq(cell, config, link_path=link_path)
    server.start()
    try:
        yield server
    finally:
        await server.stop()
