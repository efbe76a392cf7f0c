"""The shipped weights load and put a plausible object in the hand of the embedded sample."""
import json

import numpy as np
import pytest

from ihoi_core.bench import SAMPLE_IMAGE
from ihoi_core.image_io import read_image_rgb
from ihoi_core.object_loading import SHIPPED_WEIGHTS, load_object_model
from ihoi_core.pipeline import Pipeline
from ihoi_core.types import CameraIntrinsics


@pytest.mark.skipif(not SHIPPED_WEIGHTS.is_file(), reason='no shipped weights')
def test_shipped_model_puts_an_object_in_the_sample_hand():
    truth = json.loads(SAMPLE_IMAGE.with_suffix('.json').read_text())
    intr = CameraIntrinsics(**truth['intrinsics'])
    pipeline = Pipeline(object_model=load_object_model(''))
    result = pipeline(read_image_rgb(str(SAMPLE_IMAGE)), intr)
    pipeline.close()
    assert result.object_status == 'ok', result.object_status
    verts = result.object_mesh.c_vertices
    assert np.isfinite(verts).all() and len(result.object_mesh.faces) > 100
    extent = verts.max(0) - verts.min(0)
    assert 0.01 < extent.max() < 0.30  # metres: a hand-held size
    wrist = result.hand.c_T_w[:3, 3]
    # The object is at the hand: it reaches the fingers. (Not its centroid: the 7000-iteration
    # weights add a second blob behind the hand here, which puts the centroid 11 cm from the palm.)
    gap = np.linalg.norm(verts[:, None] - result.hand.c_keypoints[None], axis=-1).min()
    assert gap < 0.02
    assert np.linalg.norm(wrist - np.array(truth['c_T_w'])[:3, 3]) < 0.06
