"""The small-hand test frames: the pasted hand has the requested size and stays in the frame."""
import numpy as np
import pytest

from ihoi_core.evaluation.small_hands import FRAME_H, FRAME_W, found, small_hand_frame
from ihoi_core.mediapipe_hands import HandDetection


@pytest.mark.parametrize('fraction', [0.05, 0.15, 0.6])
def test_pasted_hand_has_the_requested_box_and_matches_its_keypoints(fraction):
    rng = np.random.default_rng(0)
    image = np.zeros((256, 256, 3), np.uint8)
    image[100:160, 80:140] = 255  # the 'hand': a white square where its keypoints are
    keypoints = np.stack([np.linspace(80, 140, 21), np.linspace(100, 160, 21)], 1)
    frame, frame_keypoints = small_hand_frame(image, keypoints, fraction, rng)
    assert frame.shape == (FRAME_H, FRAME_W, 3)
    side = (frame_keypoints.max(0) - frame_keypoints.min(0)).max()
    assert side == pytest.approx(fraction * FRAME_W, rel=0.02)
    assert (frame_keypoints >= 0).all() and (frame_keypoints < [FRAME_W, FRAME_H]).all()
    margin = 1 + 0.05 * side  # interpolation blurs the square's edges
    x0, y0 = np.ceil(frame_keypoints.min(0) + margin).astype(int)
    x1, y1 = np.floor(frame_keypoints.max(0) - margin).astype(int)
    assert (frame[y0:y1, x0:x1] > 200).all()  # the square landed under its keypoints
    near = HandDetection(frame_keypoints + 0.2 * side, np.zeros((21, 3)), 'right', 1.0)
    far = HandDetection(frame_keypoints + 0.8 * side, np.zeros((21, 3)), 'right', 1.0)
    assert found([near], frame_keypoints) and not found([far], frame_keypoints)
