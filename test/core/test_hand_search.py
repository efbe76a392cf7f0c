"""The tiled second MediaPipe pass: tile geometry, when it runs, its budget, the mapping back."""
import numpy as np
import pytest

from ihoi_core.hand_search import HandSearchConfig, needs_search, search_tiles, tile_boxes
from ihoi_core.mediapipe_hands import DetectorConfig, HandDetection


def _det(centre, side):
    """A detection whose 21 keypoints span a square box of `side` pixels around `centre`."""
    offsets = np.linspace(-side / 2, side / 2, 21)
    keypoints = np.stack([centre[0] + offsets, centre[1] + offsets[::-1]], 1)
    return HandDetection(keypoints, np.zeros((21, 3)), 'right', 0.9)


def test_tiles_cover_the_image_with_overlap():
    boxes = tile_boxes(640, 480, 2, 0.25)
    assert len(boxes) == 4
    assert boxes[0] == (0, 0, 366, 274)  # side 640 / 1.75, 480 / 1.75
    assert boxes[-1][2:] == (640, 480)
    covered = np.zeros((480, 640), bool)
    for x0, y0, x1, y1 in boxes:
        covered[y0:y1, x0:x1] = True
    assert covered.all()
    (ax0, _, ax1, _), (bx0, _, _, _) = boxes[0], boxes[1]
    assert ax1 - bx0 == pytest.approx(0.25 * (ax1 - ax0), abs=1)  # neighbours share a quarter
    assert tile_boxes(640, 480, 1, 0.25) == [(0, 0, 640, 480)]


def test_search_runs_for_no_hand_or_a_small_one_only():
    config = HandSearchConfig(budget_ms=100.0, small_hand_fraction=0.15)
    assert needs_search([], 640, 480, 2, config)
    assert needs_search([_det((100, 100), 50)], 640, 480, 2, config)  # 50 < 0.15 x 640
    assert not needs_search([_det((100, 100), 200)], 640, 480, 2, config)
    assert not needs_search([_det((100, 100), 50)], 640, 480, 1, config)  # max hands found
    assert not needs_search([], 640, 480, 2, HandSearchConfig(budget_ms=0.0))
    assert DetectorConfig.for_frames(2, tracking=True, search_budget_ms=100.0).search \
        .budget_ms == 0.0


class FakeClock:
    """A clock that only the fake detector advances."""

    def __init__(self):
        self.now_s = 0.0

    def __call__(self):
        return self.now_s


def _detector(clock, call_ms, hand_tile=None, hand=None):
    """A detector standing in for MediaPipe: finds `hand` (tile coordinates) only on the
    tile of shape `hand_tile`; records each tile's shape."""
    calls = []

    def run(tile):
        calls.append(tile.shape[:2])
        clock.now_s += call_ms / 1e3
        if hand_tile is not None and tile.shape[:2] == hand_tile and len(calls) == 2:
            return [_det(*hand)]
        return []
    return run, calls


def test_budget_limits_the_tiles_run():
    clock = FakeClock()
    run, calls = _detector(clock, 20.0)
    image = np.zeros((480, 640, 3), np.uint8)
    config = HandSearchConfig(budget_ms=70.0)
    assert search_tiles(run, image, [], 2, config, call_ms=20.0, clock=clock) == []
    assert len(calls) == 3  # a fourth call would end at 80 ms, past the budget
    clock = FakeClock()
    run, calls = _detector(clock, 20.0)
    search_tiles(run, image, [], 2, HandSearchConfig(budget_ms=1000.0), 20.0, clock)
    assert len(calls) == 4 + 9  # both levels when nothing is found


def test_a_hand_found_on_a_tile_is_mapped_back_and_stops_the_later_levels():
    clock = FakeClock()
    image = np.zeros((480, 640, 3), np.uint8)
    x0, y0, x1, y1 = tile_boxes(640, 480, 2, 0.25)[1]  # the second tile: top right
    run, calls = _detector(clock, 10.0, (y1 - y0, x1 - x0), ((50.0, 60.0), 30.0))
    found = search_tiles(run, image, [], 2, HandSearchConfig(budget_ms=1000.0), 10.0, clock)
    assert len(found) == 1
    np.testing.assert_allclose(found[0].keypoints_2d.mean(0), [x0 + 50.0, y0 + 60.0])
    assert len(calls) == 4  # the 2x2 level only


def test_the_same_hand_from_the_full_frame_is_not_added_twice():
    clock = FakeClock()
    image = np.zeros((480, 640, 3), np.uint8)
    x0, y0, x1, y1 = tile_boxes(640, 480, 2, 0.25)[1]
    full_frame = _det((x0 + 52.0, y0 + 58.0), 30.0)
    run, _ = _detector(clock, 10.0, (y1 - y0, x1 - x0), ((50.0, 60.0), 30.0))
    found = search_tiles(run, image, [full_frame], 2, HandSearchConfig(budget_ms=1000.0), 10.0,
                         clock)
    assert found == [full_frame]
