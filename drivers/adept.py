"""The Adept controller's async client over TCP (the V+ server program's line protocol).

One asyncio.Lock spans each request and its reply, so concurrent callers never interleave on the
line. Every wait has a timeout. A reply that does not come in time raises DeviceTimeout and drops the
connection (a late reply would otherwise answer the next request). A dropped connection is re-opened
on the next request, up to `reconnect_attempts` tries, and the command is sent again once: every
command of the protocol is idempotent (absolute targets, held velocities, STOP/ESTOP/RESET, queries).
Each `ERR <code>` reply becomes its typed AdeptError.
"""

from __future__ import annotations

import asyncio
import contextlib
from types import TracebackType

from drivers.adept_codec import (
    MAX_LINE_BYTES,
    Location,
    RobotStatus,
    format_command,
    parse_hello,
    parse_location,
    parse_reply,
    parse_status,
)
from drivers.capture import SessionRecorder
from drivers.deadlines import device_timeout
from drivers.errors import (
    AdeptBusy,
    DeviceDisconnected,
    DeviceError,
    DeviceTimeout,
    ProtocolError,
)
from drivers.interfaces import PositionStream
from drivers.spec import COBRA_600, RobotSpec

__all__ = ["AdeptClient", "Location", "RobotStatus"]

_BACKOFF_S = 0.05  # first pause between connection attempts; doubles each time
WATCHDOG_S = 0.25  # the controller stops a held velocity after this long without a line


class _Dropped(Exception):
    """The connection broke during an exchange (internal: becomes a retry or DeviceDisconnected)."""


class AdeptClient:
    """`async with AdeptClient("127.0.0.1", 7000) as robot: await robot.velocity(10.0, 0.0)`.

    A `drivers.interfaces.Robot` for an Adept controller running our V+ server; `spec` says which arm."""

    def __init__(
        self,
        host: str,
        port: int,
        *,
        timeout_s: float = 1.0,
        connect_timeout_s: float = 2.0,
        reconnect_attempts: int = 3,
        capture: SessionRecorder | None = None,
        spec: RobotSpec = COBRA_600,
    ) -> None:
        if timeout_s <= 0 or connect_timeout_s <= 0:
            raise ValueError("timeout_s and connect_timeout_s must be positive")
        if reconnect_attempts < 0:
            raise ValueError("reconnect_attempts must be 0 or more")
        self._spec = spec
        self.host = host
        self.port = port
        self.timeout_s = timeout_s
        self.connect_timeout_s = connect_timeout_s
        self.reconnect_attempts = reconnect_attempts
        self.capture = capture  # records every byte of every connection (drivers.capture)
        self.identity: str | None = None  # "<name> <version>" from HELLO
        self.reconnects = 0  # successful re-opens after a drop
        self._lock = asyncio.Lock()
        self._reader: asyncio.StreamReader | None = None
        self._writer: asyncio.StreamWriter | None = None
        self._ever_connected = False
        self._closed = False

    @property
    def spec(self) -> RobotSpec:
        return self._spec

    @property
    def address(self) -> str:
        return f"{self.host}:{self.port}"

    # -- drivers.interfaces.StreamedRobot: a 1.0 velocity is held until the watchdog sees 250 ms with
    # no line; a host stall that long stops the arm, so the run loop renews the velocity well within it.
    @property
    def velocity_hold_s(self) -> float | None:
        return WATCHDOG_S

    @property
    def positions(self) -> PositionStream | None:
        return None  # 1.0 has no state stream: positions by WHERE

    @property
    def clock_rate(self) -> float:
        return 1.0  # 1.0 has no controller clock to measure

    # -- lifecycle ------------------------------------------------------------------------------
    async def connect(self) -> str:
        """Open the connection and say HELLO; returns the controller's "<name> <version>"."""
        async with self._lock:
            self._closed = False
            self._drop()
            identity = await self._open_with_retries(max(1, self.reconnect_attempts))
            self._ever_connected = True
            return identity

    async def close(self) -> None:
        self._closed = True
        writer = self._writer
        self._drop()
        if writer is not None:
            with contextlib.suppress(OSError, TimeoutError):
                async with asyncio.timeout(self.timeout_s):
                    await writer.wait_closed()

    async def __aenter__(self) -> AdeptClient:
        await self.connect()
        return self

    async def __aexit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        await self.close()

    @property
    def connected(self) -> bool:
        return self._is_up()

    # -- commands -------------------------------------------------------------------------------
    async def where(self) -> Location:
        return parse_location(await self._request("WHERE"))

    async def move(
        self, x_mm: float, y_mm: float, yaw_deg: float, speed_mm_s: float, *, z_mm: float | None = None
    ) -> None:
        """Start a straight-line move (at the spec's working height unless `z_mm` says otherwise);
        returns as soon as the controller accepts it."""
        z = self._spec.z_mm if z_mm is None else z_mm
        await self._request("MOVE", x_mm, y_mm, z, yaw_deg, speed_mm_s)

    async def velocity(self, vx_mm_s: float, vy_mm_s: float, wz_deg_s: float = 0.0) -> None:
        """Hold a Cartesian velocity; the controller's watchdog stops it 250 ms after the last command."""
        await self._request("VEL", vx_mm_s, vy_mm_s, wz_deg_s)

    async def stop(self) -> None:
        await self._request("STOP")

    async def estop(self) -> None:
        await self._request("ESTOP")

    async def reset(self) -> None:
        await self._request("RESET")

    async def status(self) -> RobotStatus:
        return parse_status(await self._request("STATE"))

    # -- the exchange ---------------------------------------------------------------------------
    async def _request(self, name: str, *args: float) -> list[str]:
        line = format_command(name, *args)  # bad input fails here, before anything is sent
        return await self._request_line(name, line)

    async def _request_line(self, name: str, line: bytes) -> list[str]:
        """Send one formatted command line and return its reply's fields (retried once on a drop)."""
        async with self._lock:
            retried = False
            while True:
                if not self._is_up():
                    await self._reopen()
                try:
                    reply = await self._exchange(line)
                except _Dropped as exc:
                    self._drop()
                    if retried or self._closed or self.reconnect_attempts == 0:
                        raise DeviceDisconnected(f"connection to {self.address} lost during {name}: {exc}") from None
                    retried = True
                    continue
                return parse_reply(reply)

    async def _reopen(self) -> None:
        if self._closed:
            raise DeviceDisconnected(f"client for {self.address} is closed")
        if not self._ever_connected:
            raise DeviceDisconnected(f"not connected to {self.address}: call connect() first")
        if self.reconnect_attempts == 0:
            raise DeviceDisconnected(f"connection to {self.address} lost and reconnect_attempts is 0")
        await self._open_with_retries(self.reconnect_attempts)
        self.reconnects += 1

    async def _exchange(self, line: bytes) -> bytes:
        """Send one line and read one reply line; on any failure the connection is dropped."""
        assert self._reader is not None and self._writer is not None
        try:
            async with device_timeout(self.timeout_s):
                self._writer.write(line)
                await self._writer.drain()
                reply = await self._reader.readline()
        except TimeoutError:
            self._drop()
            command = line.decode("ascii").split()[0]
            raise DeviceTimeout(f"no reply to {command} from {self.address} within {self.timeout_s:g} s") from None
        except (ConnectionError, OSError) as exc:
            raise _Dropped(str(exc) or type(exc).__name__) from None
        except ValueError:  # asyncio's LimitOverrunError: a line longer than the protocol allows
            self._drop()
            raise ProtocolError(f"reply from {self.address} longer than {MAX_LINE_BYTES} bytes") from None
        except BaseException:
            self._drop()  # cancelled mid-exchange: the reply would answer the next request
            raise
        if not reply.endswith(b"\n"):
            raise _Dropped("end of stream")
        return reply

    async def _open_with_retries(self, attempts: int) -> str:
        last: DeviceError | None = None
        for attempt in range(attempts):
            if attempt:
                await asyncio.sleep(_BACKOFF_S * 2 ** (attempt - 1))
            self._raise_if_closed()  # close() during the backoff ends the retries
            try:
                identity = await self._open_once()
            except (DeviceDisconnected, AdeptBusy) as exc:  # refused, reset, busy: may pass
                last = exc
                continue
            self._raise_if_closed()  # close() while opening: do not keep the controller busy
            return identity
        assert last is not None
        raise last

    def _raise_if_closed(self) -> None:
        if self._closed:
            self._drop()
            raise DeviceDisconnected(f"client for {self.address} was closed while connecting")

    async def _open_once(self) -> str:
        self._drop()
        try:
            async with asyncio.timeout(self.connect_timeout_s):
                if self.capture is None:
                    self._reader, self._writer = await asyncio.open_connection(
                        self.host, self.port, limit=MAX_LINE_BYTES
                    )
                else:
                    self._reader, self._writer = await self.capture.open_connection(
                        "adept", self.host, self.port, limit=MAX_LINE_BYTES
                    )
        except TimeoutError:
            raise DeviceTimeout(
                f"cannot connect to {self.address}: no answer within {self.connect_timeout_s:g} s"
            ) from None
        except OSError as exc:
            raise DeviceDisconnected(f"cannot connect to {self.address}: {exc}") from None
        try:
            self.identity = await self._hello()
        except _Dropped as exc:
            self._drop()
            raise DeviceDisconnected(f"{self.address} closed the connection at HELLO: {exc}") from None
        except DeviceError:
            self._drop()
            raise
        return self.identity

    async def _hello(self) -> str:
        """The greeting on a fresh connection (a subclass may negotiate a version here)."""
        return parse_hello(parse_reply(await self._exchange(format_command("HELLO"))))

    def _is_up(self) -> bool:
        return (
            self._writer is not None
            and self._reader is not None
            and not self._writer.is_closing()
            and not self._reader.at_eof()
        )

    def _drop(self) -> None:
        writer, self._writer = self._writer, None
        self._reader = None
        if writer is not None:
            writer.close()
