"""MediaPipe + fit on the real photos of ../shared/dev_images (skipped when absent)."""
import numpy as np
import pytest

from ihoi_core.image_io import read_image_rgb
from ihoi_core.pipeline import Pipeline

# What SOURCES.txt says MediaPipe finds (handedness corrected for a non-mirrored camera).
EXPECTED_HANDS = {'ihoi_demo_test.jpg': 1, 'ihoi_docs_demo_03.jpg': 1,
                  'ihoi_docs_demo_06.jpg': 2, 'hamer_test2.jpg': 0}


@pytest.fixture(scope='module')
def pipeline():
    p = Pipeline()
    yield p
    p.close()


@pytest.mark.parametrize('name', sorted(EXPECTED_HANDS))
def test_hands_found_where_sources_say(dev_images, pipeline, name):
    image = read_image_rgb(str(dev_images / name))
    result = pipeline(image)
    assert len(result.hands) == EXPECTED_HANDS[name]
    if name == 'ihoi_demo_test.jpg':  # MediaPipe says 'Left' in its mirrored convention
        assert result.hands[0].handedness == 'right'
    for hand in result.hands:
        assert np.isfinite(hand.c_T_w).all() and hand.c_T_w[2, 3] > 0  # in front of the camera
        assert hand.reprojection_error_px < 0.05 * max(image.shape[:2])
        assert 0.6 <= hand.scale <= 1.5
        assert np.isfinite(hand.c_mesh_vertices).all()
    if EXPECTED_HANDS[name] == 0:
        assert result.hand is None and result.object_status == 'no hand'
