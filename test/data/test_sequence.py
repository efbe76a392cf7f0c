"""Rendered sequences: truth that follows the motion, and a save/load round trip."""
from types import SimpleNamespace

import numpy as np

from ihoi_core.data.sequence import (SequenceConfig, fit_mediapipe, load_sequence,
                                     render_sequence, save_sequence)


class _OneFit:
    """A stand-in pipeline: one right hand at the first true hand's keypoints."""

    def __init__(self, sequence):
        self.sequence, self.k = sequence, 0

    def __call__(self, image, intrinsics):
        truth = self.sequence.hands[0]
        hand = SimpleNamespace(handedness='right', articulation=truth.articulation[self.k],
                               scale=truth.scale, c_T_w=truth.c_T_w[self.k],
                               keypoints_2d=truth.keypoints_2d[self.k])
        self.k += 1
        return SimpleNamespace(hands=[hand])


def test_a_return_sequence_leaves_the_image_and_comes_back_and_round_trips(tmp_path):
    config = SequenceConfig(kind='return', frames=7, size=96)
    sequence = render_sequence(config, seed=3)
    hand = sequence.hands[0]
    assert sequence.images.shape == (7, 96, 96, 3) and sequence.images.dtype == np.uint8
    assert hand.visible[0] and hand.visible[-1] and not hand.visible[3]  # out at mid-sequence
    centre_x = hand.keypoints_2d[:, :, 0].mean(1)
    assert centre_x[3] > 96 > centre_x[0]  # it left at the right edge
    assert sequence.images[3].std() < sequence.images[0].std() + 30  # hand gone: mostly scenery
    fit_mediapipe(sequence, _OneFit(sequence))
    save_sequence(tmp_path / 'r.npz', sequence)
    loaded = load_sequence(tmp_path / 'r.npz')
    assert loaded.kind == 'return' and loaded.intrinsics == sequence.intrinsics
    np.testing.assert_array_equal(loaded.images, sequence.images)
    np.testing.assert_allclose(loaded.hands[0].c_T_w, hand.c_T_w)
    assert loaded.fits['count'].tolist() == [1] * 7
    np.testing.assert_allclose(loaded.fits['keypoints_2d'][:, 0], hand.keypoints_2d, atol=1e-4)


def test_crossing_hands_swap_sides():
    sequence = render_sequence(SequenceConfig(kind='crossing', frames=5, size=96), seed=1)
    right, left = sequence.hands
    assert (right.handedness, left.handedness) == ('right', 'left')
    x_right, x_left = (h.keypoints_2d[:, :, 0].mean(1) for h in (right, left))
    assert x_right[0] < x_left[0] and x_right[-1] > x_left[-1]
    assert right.c_T_w[0, 2, 3] < left.c_T_w[0, 2, 3]  # the right hand passes in front


def test_a_turn_sequence_turns_the_held_object_and_keeps_its_depth(tmp_path):
    sequence = render_sequence(SequenceConfig(kind='turn', frames=12, size=96), seed=0)
    steady = np.flatnonzero(sequence.grasped)
    assert len(steady) >= 3
    first, last = steady[0], steady[-1]
    np.testing.assert_allclose(sequence.w_T_o[first], sequence.w_T_o[last], atol=1e-9)
    c_R = sequence.hands[0].c_T_w[:, :3, :3]
    turned = np.degrees(np.arccos((np.trace(c_R[first].T @ c_R[last]) - 1) / 2))
    assert turned > 30.0  # a 'grasp' sequence turns only in the image plane, by 0.5 rad in all
    depth = sequence.depth
    assert depth.shape == (12, 96, 96) and depth.dtype == np.float32
    wrist_z = sequence.hands[0].c_T_w[:, 2, 3]
    for k in (0, last):
        seen = depth[k][depth[k] > 0]
        assert len(seen) > 100 and abs(np.median(seen) - wrist_z[k]) < 0.15
    sequence.fits = {'count': np.zeros(12, np.int32)}
    save_sequence(tmp_path / 't.npz', sequence)
    np.testing.assert_array_equal(load_sequence(tmp_path / 't.npz').depth, depth)


def test_a_sequence_saved_without_depth_loads_with_none(tmp_path):
    sequence = render_sequence(SequenceConfig(kind='return', frames=2, size=64), seed=0)
    sequence.depth = None
    sequence.fits = {'count': np.zeros(2, np.int32)}
    save_sequence(tmp_path / 'old.npz', sequence)
    assert load_sequence(tmp_path / 'old.npz').depth is None
