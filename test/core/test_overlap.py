"""Overlapped stages: outputs keep input order and their own stamps, the newest wins the
hand-off, each stage runs on one thread of its own, and failures do not stop the second.
The frame queue: latest wins, a stale frame is traded for the next one when that is due."""
import threading
import time

from ihoi_core.overlap import FRESH_GAPS, FrameQueue, HandOff, Overlapped


def test_outputs_keep_order_and_stamps_and_the_newest_replaces_a_waiting_one():
    release = threading.Event()
    done, first_threads, second_threads = [], set(), set()

    def first(stamp):
        first_threads.add(threading.get_ident())
        return {'stamp': stamp, 'hands': f'hands of {stamp}'}

    def second(item):
        second_threads.add(threading.get_ident())
        release.wait(5.0)  # the second stage is busy while frames 2..4 arrive
        done.append((item['stamp'], item['hands']))

    run = Overlapped(first, second)
    for stamp in range(1, 5):
        run(stamp)
        if stamp == 1:
            while run._handoff._has_item:  # frame 1 taken by the second stage
                pass
    release.set()
    assert run.close()
    # 1 was in progress; 2 and 3 were replaced in the hand-off by 4, the newest.
    assert done == [(1, 'hands of 1'), (4, 'hands of 4')]
    assert run.dropped == 2
    assert first_threads == {threading.get_ident()}
    assert len(second_threads) == 1 and second_threads != first_threads


def test_a_failing_second_stage_reports_and_keeps_serving():
    errors, done = [], []

    def second(stamp):
        if stamp == 1:
            raise ValueError('bad frame')
        done.append(stamp)

    run = Overlapped(lambda stamp: stamp, second, on_error=errors.append)
    run(1)
    while run._handoff._has_item:
        pass
    run(2)
    assert run.close()
    assert [str(e) for e in errors] == ['bad frame'] and done == [2]


def test_first_stage_none_hands_nothing_over_and_close_drains_the_waiting_item():
    slot = HandOff()
    slot.put('a')
    slot.close()
    assert slot.take() == 'a' and slot.take() is None
    done = []
    run = Overlapped(lambda stamp: None if stamp % 2 else stamp, done.append)
    for stamp in range(1, 4):
        run(stamp)
    assert run.close()
    assert done == [2]


def test_latest_frame_wins_and_counts_drops():
    queue = HandOff()
    assert queue.put(1) is False
    assert queue.put(2) is True and queue.put(3) is True
    assert queue.take(timeout=0.01) == 3 and queue.dropped == 2
    assert queue.take(timeout=0.01) is None  # empty: times out


def test_close_wakes_a_waiting_consumer_at_once():
    queue = HandOff()
    got = []
    consumer = threading.Thread(target=lambda: got.append(queue.take(timeout=30.0)))
    consumer.start()
    time.sleep(0.05)
    start = time.monotonic()
    queue.close(drop_waiting=True)
    consumer.join(timeout=5.0)
    assert not consumer.is_alive() and time.monotonic() - start < 1.0
    assert got == [None] and queue.closed
    queue.put(4)
    assert queue.take(timeout=0.01) is None  # closed stays closed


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
