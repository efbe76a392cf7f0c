"""Grasp synthesis: seeded grasps touch the object without penetrating it, and depend on it."""
import numpy as np
import pytest

from ihoi_core.data import grasp as G
from ihoi_core.data.hand_geometry import hand_geometry, joint_frames
from ihoi_core.data.objects import make_object
from ihoi_core.data.sdf_labels import MeshSDF
from ihoi_core.geometry import invert_transform, transform_points
from ihoi_core.hand_model import forward_kinematics_np, sample_articulation


def test_numpy_kinematics_and_skinning_match_the_hand_model():
    geom = hand_geometry()
    art = sample_articulation(np.random.default_rng(0), 3)
    w_T_j = joint_frames(art)
    for a, frames in zip(art, w_T_j):
        ref, _ = forward_kinematics_np(a)
        assert np.allclose(frames, ref, atol=1e-9)
    ref = geom.mesh.pose_np(art[1], 0.9)
    assert np.allclose(geom.pose(art[1], 0.9), ref, atol=1e-6)


@pytest.mark.parametrize('family', ['bottle', 'stick', 'box', 'ellipsoid', 'mug'])
def test_seeded_grasps_touch_without_penetrating(family):
    geom = hand_geometry()
    config = G.GraspConfig()
    rng = np.random.default_rng(10)
    accepted = 0
    for k in range(2):
        obj = make_object(family, rng, f'{family}_{k}')
        geo = G.ObjectGeometry(obj, rng)
        grasp = G.synthesize(geom, geo, rng, config)
        if grasp is None:
            continue
        accepted += 1
        # Re-check independently: exact SDF of every hand vertex.
        w_vertices = geom.pose(grasp.articulation, grasp.scale)
        d = MeshSDF(obj.o_vertices, obj.faces)(transform_points(invert_transform(grasp.w_T_o),
                                                                w_vertices))
        assert -d.min() <= config.max_penetration_m + 1e-6
        required, count = G.REQUIRED_CONTACTS[grasp.grasp_type]
        touching = {p for p, ids in geom.part_vertices.items() if d[ids].min() <= config.contact_m}
        assert set(required) <= touching and len(touching) >= count
        assert grasp.in_box >= config.min_in_box
    assert accepted >= 1


def test_a_grasp_that_penetrates_is_rejected():
    geom = hand_geometry()
    rng = np.random.default_rng(11)
    obj = make_object('ellipsoid', rng, 'ball')
    geo = G.ObjectGeometry(obj, rng)
    w_T_o = np.eye(4)
    w_T_o[:3, 3] = (0.05, 0.0, -0.01)  # the ball's centre inside the palm
    art = np.zeros((15, 3))
    result = G.evaluate(geom, geo, 'power_wrap', art, 1.0, w_T_o, G.GraspConfig())
    assert result.reason == 'penetration' and result.penetration_m > 0.004


def test_grasp_types_follow_the_object():
    rng = np.random.default_rng(12)
    pen = G.ObjectGeometry(make_object('stick', np.random.default_rng(1), 'pen'), rng)
    book = G.ObjectGeometry(make_object('box', np.random.default_rng(6), 'book'), rng)  # 11x9x2
    pen_w = G.type_weights(pen, 1.0)
    assert pen_w['flat_palm'] == 0 and pen_w['precision_pinch'] > 0 and pen_w['power_wrap'] > 0
    book_w = G.type_weights(book, 1.0)
    assert book_w['flat_palm'] > 0 and book_w['lateral'] > 0 and book_w['power_wrap'] > 0
    # Different objects get different hand shapes: a pen's wrap closes the hand much further
    # than an 8 cm ball's.
    geom = hand_geometry()
    ball = G.ObjectGeometry(make_object('ellipsoid', np.random.default_rng(7), 'ball'), rng)
    flex = {}
    for name, geo in (('pen', pen), ('ball', ball)):
        grasp = G.synthesize(geom, geo, np.random.default_rng(3), G.GraspConfig(),
                             grasp_type='power_wrap')
        assert grasp is not None
        flex[name] = grasp.articulation[:12, 1].mean()  # finger flexion, thumb excluded
    assert flex['pen'] > flex['ball'] + 0.2
