"""The simulated cell in real (optionally scaled) time: one World behind the joystick's pty and the
Adept controller's TCP server, so the real drivers talk to it as to hardware.

    async with SimCell(part=get_builtin("circle"), time_scale=5.0, adept_port=0) as cell:
        async with JoystickClient(cell.serial_url) as js, AdeptClient(*cell.adept_address) as robot:
            ...

The state stream of protocol 1.1 listens on the command port + 1 (`cell.stream_address`).
World time runs `time_scale` times faster than the wall clock. The world is not thread-safe: use
the cell only from the event loop that started it. Reading `cell.world` first advances it to now.
"""

from __future__ import annotations

import contextlib
from pathlib import Path
from types import TracebackType

from drivers.sim.adept_server import AdeptServer
from drivers.sim.clock import SimClock
from drivers.sim.config import CellConfig
from drivers.sim.robot import RobotState
from drivers.sim.serial_server import SerialSensorServer
from drivers.sim.stream_server import StateStreamServer, start_beside
from drivers.sim.world import World
from fitting.parts import Part


class SimCell:
    def __init__(
        self,
        config: CellConfig | None = None,
        part: Part | None = None,
        *,
        time_scale: float = 1.0,
        adept_host: str = "127.0.0.1",
        adept_port: int = 7000,
        serial_link: str | Path | None = None,
    ) -> None:
        if not 0 <= adept_port <= 65535:
            raise ValueError(f"adept_port {adept_port} not in 0..65535 (0 picks a free port)")
        self._world = World(config, part)
        self.clock = SimClock(time_scale)
        self.sensor = SerialSensorServer(self._world, self.clock, link_path=serial_link)
        self.controller = AdeptServer(self._now, host=adept_host, port=adept_port)
        self.stream = StateStreamServer(self._world, self.clock, self._now, host=adept_host)
        # Both sample on their own ticks, on the way, in time order: the sensor steps the stream too.
        self.sensor.then_sample_through = self.stream.sample_through
        self._world.before_advance = self.sensor.sample_through
        self._started = False

    # -- lifecycle ------------------------------------------------------------------------------
    async def start(self) -> None:
        """Start the clock, the pty and the TCP server. On failure nothing is left running."""
        if self._started:
            raise RuntimeError("SimCell already started")
        self.clock.start(self._world.t_s)
        self.sensor.start()
        try:
            await start_beside(self.controller, self.stream)
        except BaseException:
            await self.sensor.stop()
            raise
        self._started = True

    async def stop(self) -> None:
        """Stop the robot, close every connection and the pty. Safe to call twice."""
        if not self._started:
            return
        self._started = False
        robot = self._now().robot
        if robot.state is RobotState.MOVING:
            robot.command_stop()
        await self.stream.stop()
        await self.controller.stop()
        await self.sensor.stop()

    async def __aenter__(self) -> SimCell:
        await self.start()
        return self

    async def __aexit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        await self.stop()

    @property
    def running(self) -> bool:
        return self._started

    # -- what clients connect to ----------------------------------------------------------------
    @property
    def serial_url(self) -> str:
        """The pty's device path (the symlink's target when `serial_link` is set)."""
        return self.sensor.device_path

    @property
    def adept_address(self) -> tuple[str, int]:
        return self.controller.address

    @property
    def stream_address(self) -> tuple[str, int]:
        """The state stream (protocol 1.1): the command port + 1."""
        return self.stream.address

    @property
    def time_scale(self) -> float:
        return self.clock.time_scale

    # -- the world ------------------------------------------------------------------------------
    def _now(self) -> World:
        world = self._world
        world.advance(max(self.clock.now(), world.t_s))
        return world

    @property
    def world(self) -> World:
        """The one world both servers view, advanced to now."""
        return self._now()

    # -- the SimulatedCell capability (drivers.interfaces) -----------------------------------------
    def set_part(self, part: Part | None) -> None:
        self._now().set_part(part)

    @property
    def part(self) -> Part | None:
        return self._world.part

    def true_jaw_contact_s_mm(self, x_mm: float, y_mm: float, yaw_deg: float) -> float | None:
        world = self._now()
        if world.wrist is None or world.part is None:
            return None
        return float(world.wrist.contact(world.part, x_mm, y_mm, yaw_deg).part_s_mm)

    def true_pose(self) -> tuple[float, float, float, str]:
        r = self._now().robot
        return r.x_mm, r.y_mm, r.yaw_deg, r.state.value

    # -- fault injection --------------------------------------------------------------------------
    def pause_sensor(self) -> None:
        """The sensor's frames stop reaching the host, as with a loose cable (it still answers RATE/TARE):
        it keeps sampling on its own clock, so after `resume_sensor` its seq shows the frames lost."""
        self.sensor.pause()

    def resume_sensor(self) -> None:
        self.sensor.resume()

    def inject_serial_garbage(self, data: bytes) -> None:
        """Raw bytes onto the serial line, between frames."""
        self.sensor.inject(data)

    async def drop_robot_connection(self) -> None:
        """The controller closes the controlling TCP connection; the robot stops; serving goes on."""
        await self.controller.drop_connection()

    def inject_robot_fault(self, detail: str) -> None:
        """A controller motion error: the arm halts at once; the stop record says `fault` (1.1)."""
        self._now().robot.inject_fault(detail)

    def drop_stream_clients(self) -> int:
        """The state stream resets every client's connection (they may connect again)."""
        return self.stream.drop_clients()

    def mute_robot(self, muted: bool) -> None:
        """While muted the controller reads commands but never replies (nor acts, nor feeds the watchdog)."""
        self.controller.muted = muted

    async def close_serial_port(self) -> None:
        """The serial port vanishes (as an unplugged USB adapter): clients see it disconnect."""
        with contextlib.suppress(OSError):
            await self.sensor.stop()
