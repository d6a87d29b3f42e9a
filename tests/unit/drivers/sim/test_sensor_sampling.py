"""The simulated joystick samples on its own clock, as a real sensor does: each frame's force is the
world's at the frame's own instant, even when the simulator's process was starved and a request
brought the world past several frame instants before the sensor's loop woke. (Sampled late, those
frames paired on the host with the arm's position at their nominal time, not the one they were taken
at: 0.1-0.4 mm off at --time-scale 10 on a loaded host.)"""

from __future__ import annotations

import asyncio
import itertools
import time

import pytest

from drivers.sim.cell import SimCell
from drivers.sim.config import CellConfig
from drivers.sim.world import JoystickFrame
from fitting.library import get_builtin

BLOCKS = 5
BLOCK_S = 0.035  # the event loop held: 3-4 frame instants pass at 100 Hz


@pytest.mark.asyncio
async def test_frames_are_sampled_at_their_own_instants_whoever_moves_the_world() -> None:
    async with SimCell(CellConfig(seed=0), get_builtin("circle"), adept_port=0) as cell:
        world = cell.world
        period_s = 1.0 / cell.sensor.effective_rate_hz
        sampled: list[tuple[int, float, float]] = []  # (seq, frame time, robot clock) at each sample
        more = asyncio.Event()
        original = world.sample_joystick

        def recording() -> JoystickFrame:
            frame = original()
            sampled.append((frame.seq, frame.t_s, world.robot.t_s))
            more.set()
            return frame

        world.sample_joystick = recording  # type: ignore[method-assign]
        burst_sizes = []
        for _ in range(BLOCKS):
            more.clear()
            await asyncio.wait_for(more.wait(), 2.0)  # the sensor's loop runs
            time.sleep(BLOCK_S)  # noqa: ASYNC251 -- the simulator's process starved: its loop cannot run
            before = len(sampled)
            cell.world  # a request arrives first and brings the world to now  # noqa: B018
            burst_sizes.append(len(sampled) - before)
        more.clear()
        await asyncio.wait_for(more.wait(), 2.0)
    assert min(burst_sizes) >= 2  # the request's advance sampled the frames it passed
    seqs = [s for s, _, _ in sampled]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))  # none lost, none twice
    times = [t for _, t, _ in sampled]
    steps = [b - a for a, b in itertools.pairwise(times)]
    assert max(abs(d - period_s) for d in steps) < 1e-9  # periodic in world time, across every block
    assert all(abs(t - robot_t) < 1e-12 for _, t, robot_t in sampled)  # the world was there when sampled
