"""Hand tracks on synthetic hands: crossing hands, a hand leaving and coming back, time jumps."""
import numpy as np

from ihoi_core.tracking import HandTracker, TrackerConfig
from ihoi_core.types import HandResult

_TEMPLATE = np.random.default_rng(0).uniform(-40.0, 40.0, (21, 2))  # a hand box of ~80 px


def _hand(side: str, centre_px, score: float = 0.95, size: float = 1.0,
          c_wrist_m=None) -> HandResult:
    """A hand at centre_px; with c_wrist_m, placed there by depth."""
    keypoints = size * _TEMPLATE + np.asarray(centre_px, float)
    c_T_w = np.eye(4)
    if c_wrist_m is not None:
        c_T_w[:3, 3] = c_wrist_m
    return HandResult(side, score, np.zeros((15, 3)), 1.0, c_T_w, keypoints,
                      np.zeros((21, 3)), 0.0, np.zeros((0, 3)), np.zeros((0, 3), np.int32),
                      depth_used=c_wrist_m is not None)


def test_two_crossing_hands_keep_their_ids():
    tracker = HandTracker()
    ids = []
    for k in range(31):  # the two hands swap places, passing through each other at k = 15
        x = 100.0 + 10.0 * k
        hands = [_hand('left', (x, 200.0)), _hand('right', (400.0 - x + 100.0, 210.0))]
        ids.append(tracker.update(hands, k / 30.0).track_ids)
    assert ids[0] == [0, 1]
    assert all(frame == [0, 1] for frame in ids)


def test_crossing_hands_of_the_same_side_reported_keep_their_ids_by_motion():
    tracker = HandTracker()
    for k in range(31):  # both reported 'right' (a handedness mix-up), crossing vertically apart
        x = 100.0 + 10.0 * k
        hands = [_hand('right', (x, 100.0)), _hand('right', (400.0 - x + 100.0, 300.0))]
        assert tracker.update(hands, k / 30.0).track_ids == [0, 1]


def test_a_hand_that_leaves_and_comes_back_soon_keeps_its_id():
    tracker = HandTracker(TrackerConfig(keep_lost_s=1.0))
    for k in range(10):
        assert tracker.update([_hand('right', (100.0 + 5 * k, 200.0))], k / 30.0).track_ids == [0]
    for k in range(10, 25):  # out of view for half a second
        assert tracker.update([], k / 30.0).track_ids == []
    back = tracker.update([_hand('right', (120.0, 230.0))], 25 / 30.0)
    assert back.track_ids == [0] and back.new == [False]


def test_a_hand_away_too_long_or_ambiguous_gets_a_new_id():
    tracker = HandTracker(TrackerConfig(keep_lost_s=0.5))
    tracker.update([_hand('right', (100.0, 200.0))], 0.0)
    for stamp_s in (0.3, 0.6, 0.9):
        tracker.update([], stamp_s)
    assert tracker.update([_hand('right', (100.0, 200.0))], 1.0).track_ids == [1]
    tracker = HandTracker()
    tracker.update([_hand('right', (100.0, 200.0)), _hand('right', (300.0, 200.0))], 0.0)
    tracker.update([], 0.1)
    # Two lost right hands, two returning far from both: which is which is not clear.
    back = tracker.update([_hand('right', (400.0, 300.0)), _hand('right', (0.0, 300.0))], 0.2)
    assert back.track_ids == [2, 3]


def test_a_hand_hidden_behind_the_other_is_found_again_where_its_motion_leads():
    tracker = HandTracker()
    ids = []
    for k in range(30):  # the left hand passes behind the right one: unseen for frames 12-17
        right = _hand('right', (300.0, 200.0))
        left = _hand('left', (100.0 + 15.0 * k, 200.0))
        hands = [right] if 12 <= k <= 17 else [right, left]
        ids.append(tracker.update(hands, k / 30.0).track_ids)
    assert all(frame == [0, 1] for frame in ids if len(frame) == 2)
    assert all(frame == [0] for frame in ids if len(frame) == 1)


def _overlapping_hands(depth: bool) -> list[list[int]]:
    """A near right hand seen once, then only a far left hand moving towards it; where they
    overlap in the image, the one detection is the near hand (crossing_3 of docs/video.md)."""
    near, far = ((0.0, 0.0, 0.75), (0.0, 0.0, 0.90)) if depth else (None, None)
    tracker = HandTracker()
    ids = [tracker.update([_hand('right', (220.0, 200.0), c_wrist_m=near),
                           _hand('left', (300.0, 200.0), c_wrist_m=far)], 0.0).track_ids]
    for k in range(1, 12):
        ids.append(tracker.update([_hand('left', (300.0 - 5.0 * k, 200.0), c_wrist_m=far)],
                                  k / 30.0).track_ids)
    for k in range(12, 16):  # MediaPipe's one detection is on the near hand, its side flipping
        side = 'left' if k % 2 else 'right'
        ids.append(tracker.update([_hand(side, (240.0 + 2.0 * k, 200.0), c_wrist_m=near)],
                                  k / 30.0).track_ids)
    return ids


def test_with_depth_a_detection_passing_to_the_nearer_hand_keeps_the_ids_apart():
    ids = _overlapping_hands(depth=True)
    assert ids[0] == [0, 1] and all(frame == [1] for frame in ids[1:12])
    assert all(frame == [0] for frame in ids[12:])  # the near right hand's id, not the far one's
    # Without depth nothing in the image tells them apart: the far hand's track takes it.
    assert all(frame == [1] for frame in _overlapping_hands(depth=False)[12:])


def test_a_depth_placement_that_fails_for_a_while_keeps_the_id():
    tracker = HandTracker()
    for k in range(20):  # from frame 10 on the depth puts the wrist 10 cm off (an occluder)
        wrist = (0.0, 0.0, 0.6 if k < 10 else 0.5)
        assert tracker.update([_hand('right', (200.0, 200.0), c_wrist_m=wrist)],
                              k / 30.0).track_ids == [0]


def test_a_jump_beyond_the_gate_is_a_new_track():
    tracker = HandTracker()
    tracker.update([_hand('right', (100.0, 200.0)), _hand('left', (500.0, 200.0))], 0.0)
    # The right hand jumps 4 boxes in one frame while the left one stays: the right hand is new.
    out = tracker.update([_hand('right', (420.0, 200.0)), _hand('left', (500.0, 200.0))], 0.033)
    assert out.track_ids == [2, 1]


def test_a_fit_that_shrinks_for_a_frame_keeps_its_id():
    tracker = HandTracker()
    for k in range(5):
        assert tracker.update([_hand('right', (200.0, 200.0))], k / 30.0).track_ids == [0]
    # MediaPipe's keypoints collapse to a quarter of the hand, with the side flipped, and come
    # back: the motion is measured in the larger of the two boxes, not in the collapsed one.
    assert tracker.update([_hand('left', (200.0, 200.0), size=0.25)], 5 / 30.0).track_ids == [0]
    assert tracker.update([_hand('right', (200.0, 200.0))], 6 / 30.0).track_ids == [0]


def test_a_stamp_going_back_or_a_gap_resets_the_tracks():
    tracker = HandTracker(TrackerConfig(reset_gap_s=2.0))
    tracker.update([_hand('right', (100.0, 200.0))], 10.0)
    looped = tracker.update([_hand('right', (100.0, 200.0))], 0.0)
    assert looped.reset and looped.track_ids == [1] and looped.ended == [0]
    gap = tracker.update([_hand('right', (100.0, 200.0))], 5.0)
    assert gap.reset and gap.track_ids == [2]
    steady = tracker.update([_hand('right', (100.0, 200.0))], 5.5)
    assert not steady.reset and steady.track_ids == [2]
