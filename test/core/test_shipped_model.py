"""The shipped weights load and put a plausible object in the hand of the embedded sample."""
import json

import numpy as np
import pytest

from ihoi_core.bench import SAMPLE_IMAGE
from ihoi_core.image_io import read_image_rgb
from ihoi_core.object_loading import load_object_model
from ihoi_core.sdf import SHIPPED_RGBD_WEIGHTS, SHIPPED_WEIGHTS
from ihoi_core.pipeline import Pipeline, PipelineConfig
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


@pytest.mark.skipif(not SHIPPED_WEIGHTS.is_file(), reason='no shipped weights')
def test_refinement_with_the_shipped_model_on_the_sample():
    """`--refine` end to end: the real object model's field, the refinement, the recompute."""
    truth = json.loads(SAMPLE_IMAGE.with_suffix('.json').read_text())
    pipeline = Pipeline(PipelineConfig(refine=True), load_object_model(''))
    result = pipeline(read_image_rgb(str(SAMPLE_IMAGE)), CameraIntrinsics(**truth['intrinsics']))
    pipeline.close()
    assert 'refine' in result.timings_ms and result.object_status == 'ok'
    assert np.isfinite(result.hand.articulation).all()
    assert np.isfinite(result.object_mesh.c_vertices).all()


@pytest.mark.skipif(not SHIPPED_WEIGHTS.is_file(), reason='no shipped weights')
def test_reconstruct_gives_each_hand_of_a_photo_its_own_object(dev_images, tmp_path):
    """`ihoi reconstruct` on the photo with two hands on a bottle: a mesh pair per hand."""
    import trimesh

    from ihoi_core.cli import main
    out = tmp_path / 'ihoi_docs_demo_06'
    out.mkdir()
    (out / 'object_2.ply').write_text('from an earlier run')  # must not pass for this run's
    assert main(['reconstruct', str(dev_images / 'ihoi_docs_demo_06.jpg'), '-o',
                 str(tmp_path)]) == 0
    assert sorted(p.name for p in out.glob('*.ply')) == [
        'hand.ply', 'hand_1.ply', 'object.ply', 'object_1.ply']
    summary = json.loads((out / 'result.json').read_text())
    assert summary['object_status'] == 'ok' and len(summary['hands']) == 2
    (other,) = summary['other_objects']
    assert other['object_status'] == 'ok' and other['hand_index'] in (0, 1)
    assert summary['hands'][other['hand_index']] != summary['hand']
    for suffix in ('', '_1'):
        hand = trimesh.load(out / f'hand{suffix}.ply', process=False)
        obj = trimesh.load(out / f'object{suffix}.ply', process=False)
        assert 0.01 < (obj.vertices.max(0) - obj.vertices.min(0)).max() < 0.30
        gap = np.linalg.norm(obj.vertices[:, None] - hand.vertices[None, ::10], axis=-1).min()
        assert gap < 0.02  # each object reaches its own hand


@pytest.mark.skipif(not SHIPPED_RGBD_WEIGHTS.is_file(), reason='RGB-D weights not installed')
def test_the_rgbd_checkpoint_is_the_shipped_depth_model_and_places_the_demo_object():
    from ihoi_core.bench import DEPTH_IMAGE, DEPTH_SAMPLE, depth_sample_intrinsics
    from ihoi_core.depth import load_depth_file
    from ihoi_core.object_loading import resolve_checkpoint
    from ihoi_core.sdf.checkpoint import load_model
    assert resolve_checkpoint('rgbd') == SHIPPED_RGBD_WEIGHTS
    assert load_model(SHIPPED_RGBD_WEIGHTS)[0].cfg.depth_inputs
    pipeline = Pipeline(object_model=load_object_model('rgbd'))
    image, intrinsics = read_image_rgb(str(DEPTH_IMAGE)), depth_sample_intrinsics()
    with_depth = pipeline(image, intrinsics, depth=load_depth_file(DEPTH_SAMPLE))
    rgb_only = pipeline(image, intrinsics)
    pipeline.close()
    assert with_depth.object_status == 'ok' and rgb_only.object_status == 'ok'
    assert with_depth.hand.depth_used
    truth = json.loads(DEPTH_IMAGE.with_suffix('.json').read_text())
    wrist = np.asarray(truth['c_T_w'])[:3, 3]
    depth_z = with_depth.object_mesh.c_vertices[:, 2].mean()
    rgb_z = rgb_only.object_mesh.c_vertices[:, 2].mean()
    assert abs(depth_z - wrist[2]) < 0.1 < abs(rgb_z - wrist[2])  # the true hand is 0.83 m away
