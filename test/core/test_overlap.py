"""Overlapped stages: outputs keep input order and their own stamps, the newest wins the
hand-off, each stage runs on one thread of its own, and failures do not stop the second."""
import threading
import time

from ihoi_core.overlap import HandOff, Overlapped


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
