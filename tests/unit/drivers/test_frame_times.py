"""drivers/frame_times: when a periodic sensor took each frame, from its seq and its arrival time.
Outcomes against the true sampling instants: a jittery line, a host stall whose frames all arrive
late at once, a long silence, a restarted sensor, and a sensor that is not periodic."""

from __future__ import annotations

import numpy as np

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


def test_a_long_silence_or_a_restarted_sensor_starts_afresh() -> None:
    _, arrived = arrivals(1000, seed=2)
    ft = FrameTimes()
    for k, a in enumerate(arrived):
        ft.taken_at(k, float(a))
    assert ft.period_s is not None and abs(ft.period_s - PERIOD_S) < 1e-6
    later = float(arrived[-1]) + 5.0  # the line was closed for 5 s: seq may have wrapped unseen
    assert ft.taken_at(999 + 10, later) == later  # no model across the silence: the arrival itself
    assert ft.period_s is None
    ft2 = FrameTimes()
    for k, a in enumerate(arrived):
        ft2.taken_at(k, float(a))
    assert ft2.taken_at(0, float(arrived[-1]) + 0.001) == float(arrived[-1]) + 0.001  # seq went back: a restart
    assert ft2.period_s is None


def test_a_sensor_that_is_not_periodic_falls_back_to_arrival_times() -> None:
    rng = np.random.default_rng(3)
    gaps = np.where(np.arange(3000) < 1500, PERIOD_S, 0.05 * rng.random(3000))
    arrived = 10.0 + np.cumsum(gaps)
    ft = FrameTimes()
    est = np.array([ft.taken_at(k, float(a)) for k, a in enumerate(arrived)])
    assert ft.misses > 0
    assert np.all(est <= arrived + 1e-12)
    assert np.sum(est[1500:] == arrived[1500:]) >= 30  # the model gave up and started afresh
