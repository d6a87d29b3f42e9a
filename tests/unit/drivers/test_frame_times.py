"""drivers/frame_times: when a periodic sensor took each frame, from its seq and its arrival time.
Outcomes against the true sampling instants: a jittery line, a host stall whose frames all arrive
late at once, a stall longer than the silence limit, a paused sensor, a restarted sensor, and a sensor that is not periodic."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.frame_times import SEQ_MODULO, FrameTimes

PERIOD_S = 0.001  # a simulator at --time-scale 10: 1000 frames per host second


def arrivals(n: int, *, seed: int = 0, t0_s: float = 50.0) -> tuple[np.ndarray, np.ndarray]:
    """True instants and arrivals with a line latency of 0.2 ms plus an exponential tail (mean 2 ms)."""
    rng = np.random.default_rng(seed)
    taken = t0_s + PERIOD_S * np.arange(n)
    return taken, taken + 0.0002 + rng.exponential(0.002, n)


def test_a_jittery_line_is_undone_to_a_fraction_of_its_latency() -> None:
    taken, arrived = arrivals(5000)
    ft = FrameTimes()
    est = np.array([ft.taken_at(k % SEQ_MODULO, float(a)) for k, a in enumerate(arrived)])
    err = (est - taken)[500:]  # once the model has its frames
    assert np.all(err >= -1e-9)  # never before the instant (the envelope is a lower bound plus latency)
    assert np.percentile(err, 99) < 0.0004  # vs. the arrivals' own p99 of ~9 ms
    assert np.all(est <= arrived + 1e-12)


def test_a_stall_whose_frames_arrive_together_is_bridged() -> None:
    taken, arrived = arrivals(4000, seed=1)
    stall = slice(3000, 3150)  # 150 ms of frames the host could not read, all read at its end
    arrived[stall] = arrived[stall.stop - 1]
    ft = FrameTimes()
    est = np.array([ft.taken_at(k, float(a)) for k, a in enumerate(arrived)])
    err = est - taken
    assert np.abs(err[stall]).max() < 0.001  # each backlog frame at its own instant (arrivals: up to 150 ms late)
    assert np.abs(err[3150:]).max() < 0.001


def arrivals_at(period_s: float, n: int, *, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    taken = 50.0 + period_s * np.arange(n)
    return taken, taken + 0.0002 + rng.exponential(0.002, n)


@pytest.mark.parametrize("period_s", [PERIOD_S, 0.01])  # the simulator at --time-scale 10; a sensor at 100 Hz
def test_a_host_stall_longer_than_the_silence_limit_is_bridged(period_s: float) -> None:
    n = round(6.0 / period_s)
    taken, arrived = arrivals_at(period_s, n, seed=4)
    start = round(3.0 / period_s)
    stall = slice(start, start + round(1.2 / period_s))  # 1.2 s the host could not read (> max_silence_s)
    backlog = stall.stop - stall.start
    arrived[stall] = arrived[stall.stop - 1] + 2e-5 * np.arange(backlog)  # then read at once, 20 us a frame
    ft = FrameTimes()
    est = np.array([ft.taken_at(k % SEQ_MODULO, float(a)) for k, a in enumerate(arrived)])
    err = est - taken
    assert ft.bridged == 1
    assert np.abs(err[stall]).max() < 0.001  # each backlog frame at its own instant (arrivals: up to 1.2 s late)
    assert np.abs(err[stall.stop:]).max() < 0.001  # and the frames after it
    assert np.all(est <= arrived + 1e-12)


def test_a_silence_whose_frames_do_not_catch_up_starts_afresh() -> None:
    # The line went quiet for 5 s and its seq went on from where it was (a sensor that paused): the model
    # places the next frames 5 s early, their lag does not shrink as a backlog's would, and it gives up.
    _, arrived = arrivals(1000, seed=2)
    ft = FrameTimes()
    for k, a in enumerate(arrived):
        ft.taken_at(k, float(a))
    assert ft.period_s is not None and abs(ft.period_s - PERIOD_S) < 1e-6
    _, after = arrivals(200, seed=5, t0_s=float(arrived[-1]) + 5.0)
    est = np.array([ft.taken_at(1000 + k, float(a)) for k, a in enumerate(after)])
    given_up = ft.min_frames + 1  # late frames allowed after a silence, before they must have caught up
    assert ft.bridged == 1 and ft.period_s is None
    assert np.array_equal(est[given_up:], after[given_up:])  # no model any more: the arrivals themselves


def test_a_restarted_sensor_starts_afresh() -> None:
    _, arrived = arrivals(1000, seed=2)
    for seq, silence_s in ((999 + 5000, 1.5), (0, 0.001), (999, 0.001)):  # ahead of the clock; back; repeated
        ft = FrameTimes()
        for k, a in enumerate(arrived):
            ft.taken_at(k, float(a))
        later = float(arrived[-1]) + silence_s
        assert ft.taken_at(seq, later) == later, seq  # no model across a restart: the arrival itself
        assert ft.period_s is None and ft.bridged == 0


def test_a_sensor_that_is_not_periodic_falls_back_to_arrival_times() -> None:
    rng = np.random.default_rng(3)
    gaps = np.where(np.arange(3000) < 1500, PERIOD_S, 0.05 * rng.random(3000))
    arrived = 10.0 + np.cumsum(gaps)
    ft = FrameTimes()
    est = np.array([ft.taken_at(k, float(a)) for k, a in enumerate(arrived)])
    assert ft.misses > 0
    assert np.all(est <= arrived + 1e-12)
    assert np.sum(est[1500:] == arrived[1500:]) >= 30  # the model gave up and started afresh
