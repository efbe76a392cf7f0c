"""The node's ROS-free plumbing: throttled warnings, latency windows, the frame queue."""

import threading
import time

import numpy as np

from ihoi_ros.worker import (FRESH_GAPS, FrameQueue, StageStats, ThrottledWarnings,
                             window_summary)


def _queue_after_a_steady_camera(fresh: bool, interval_s: float = 1.0):
    """A FrameQueue on a fake clock after FRESH_GAPS frames every `interval_s`, all but the
    last dropped; the clock is then the last frame's arrival."""
    now, drops = [0.0], []
    queue = FrameQueue(fresh, on_drop=lambda: drops.append(1), clock=lambda: now[0])
    for index in range(FRESH_GAPS + 1):
        now[0] = index * interval_s
        queue.put(index)
    assert len(drops) == FRESH_GAPS and queue.interval_s() == interval_s
    return queue, now, drops


def test_frame_queue_latest_wins_and_a_fresh_frame_is_taken_at_once():
    queue, now, drops = _queue_after_a_steady_camera(fresh=True)
    now[0] += 0.4  # waited less than half the interval
    start_s = time.perf_counter()
    assert queue.take(timeout=5.0) == (FRESH_GAPS, FRESH_GAPS * 1.0)
    assert time.perf_counter() - start_s < 0.5 and len(drops) == FRESH_GAPS


def test_frame_queue_trades_a_stale_frame_for_the_next_one():
    queue, now, drops = _queue_after_a_steady_camera(fresh=True)
    last_s = now[0]
    now[0] = last_s + 0.7  # stale: the next frame is due by 1.2 intervals, 0.5 s from now

    def next_frame():
        now[0] = last_s + 1.0
        queue.put('next')
    threading.Timer(0.05, next_frame).start()
    assert queue.take(timeout=5.0) == ('next', last_s + 1.0)
    assert len(drops) == FRESH_GAPS + 1  # the stale frame, never processed, is counted


def test_frame_queue_keeps_a_stale_frame_when_the_next_one_does_not_come():
    queue, now, drops = _queue_after_a_steady_camera(fresh=True)
    last_s = now[0]
    now[0] = last_s + 0.9  # the wait ends 0.3 s from now without a frame (lost in transport)
    assert queue.take(timeout=5.0) == (FRESH_GAPS, last_s)
    assert len(drops) == FRESH_GAPS


def test_frame_queue_without_fresh_takes_the_stale_frame_at_once():
    queue, now, drops = _queue_after_a_steady_camera(fresh=False)
    now[0] += 0.9
    start_s = time.perf_counter()
    assert queue.take(timeout=5.0) == (FRESH_GAPS, FRESH_GAPS * 1.0)
    assert time.perf_counter() - start_s < 0.2


def test_frame_queue_take_returns_none_once_closed():
    queue = FrameQueue()
    queue.put('frame')
    queue.close(drop_waiting=True)
    assert queue.take(timeout=0.1) is None and queue.closed


def test_throttled_warnings_per_kind_of_problem():
    now = [100.0]
    warnings = ThrottledWarnings(period_s=5.0, clock=lambda: now[0])
    assert warnings.filter('truncated image data: 10 bytes') == 'truncated image data: 10 bytes'
    assert warnings.filter('truncated image data: 12 bytes') is None  # same kind, numbers aside
    assert warnings.filter("unsupported image encoding 'yuv422'") is not None  # another kind
    now[0] += 5.1
    assert warnings.filter('truncated image data: 14 bytes') == \
        'truncated image data: 14 bytes (1 similar since the last warning)'
    assert warnings.filter('truncated image data: 16 bytes') is None


def test_stage_stats_window_percentiles_and_reset():
    stats = StageStats()
    rng = np.random.default_rng(5)
    values = rng.uniform(10, 20, 101)
    for value in values:
        stats.add_timings({'detect': value})
    stats.count('processed', 101)
    latency, counts = stats.take_window()
    median, p90, n = latency['detect']
    assert n == 101 and median == np.median(values) and p90 == np.percentile(values, 90)
    assert counts == {'processed': 101}
    assert stats.take_window() == ({}, {})  # reset
    assert stats.totals['processed'] == 101  # totals kept


def test_window_summary_names_every_count():
    line, values = window_summary({'detect': (12.0, 15.0, 3)}, {'received': 30, 'dropped': 27,
                                                                'processed': 3, 'lost': 4}, 5.0)
    assert line.startswith('30 received, 3 processed (0.6 Hz), 27 dropped, 4 lost in transport, '
                           '0 bad, 0 failed')
    assert values['lost_in_window'] == '4'
    assert 'detect 12/15' in line and '0 with a hand, 0 object meshes' in line
    assert values['detect_ms_p90'] == '15.0' and values['bad_in_window'] == '0'
