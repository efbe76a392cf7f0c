"""The node's ROS-free plumbing: throttled warnings, latency windows."""

import numpy as np

from ihoi_ros.worker import StageStats, ThrottledWarnings, window_summary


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
