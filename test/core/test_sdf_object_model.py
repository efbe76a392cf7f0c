"""The object stage: weights loading errors, status paths, the camera frame and left hands."""
import numpy as np
import pytest
import torch

from ihoi_core.frames import NORM_CENTER_W, NORM_HALF_SIZE_M
from ihoi_core.geometry import make_transform, rot_x, rot_z
from ihoi_core.sdf.checkpoint import FORMAT, WeightsError, load_model, save_atomic
from ihoi_core.sdf.config import DecoderConfig, EncoderConfig, InferenceConfig, ModelConfig
from ihoi_core.sdf.network import HandObjectSDF
from ihoi_core.sdf.hand_view import right_hand_view
from ihoi_core.sdf.object_model import SDFObjectModel
from ihoi_core.types import CameraIntrinsics, HandResult

SMALL = ModelConfig(EncoderConfig(crop_size=64, stem_channels=8, stage_channels=(8, 16, 16, 16),
                                  pixel_dim=4, global_dim=8), DecoderConfig(hidden=32))
MIRROR = np.diag([-1.0, 1.0, 1.0])
ZFLIP = np.diag([1.0, 1.0, -1.0])


def _hand(handedness='right', c_T_w=None):
    if c_T_w is None:
        rot = rot_z(0.4) @ rot_x(0.2)
        c_T_w = make_transform(rot, np.array([0.02, -0.01, 0.5]) - rot @ NORM_CENTER_W)
    return HandResult(handedness, 1.0, np.zeros((15, 3)), 1.0, c_T_w, np.zeros((21, 2)),
                      np.zeros((21, 3)), 0.0, np.zeros((0, 3)), np.zeros((0, 3), np.int32))


INTR = CameraIntrinsics(300.0, 300.0, 150.0, 110.0, 320, 240)
IMAGE = np.random.default_rng(0).integers(0, 255, (240, 320, 3), dtype=np.uint8)


def test_missing_weights_file(tmp_path):
    with pytest.raises(WeightsError, match='not found'):
        SDFObjectModel(tmp_path / 'nope.pt')


def test_corrupt_weights_file(tmp_path):
    path = tmp_path / 'bad.pt'
    path.write_bytes(b'\x00garbage' * 100)
    with pytest.raises(WeightsError, match='corrupt'):
        SDFObjectModel(path)
    foreign = tmp_path / 'foreign.pt'
    torch.save({'state_dict': {}}, foreign)
    with pytest.raises(WeightsError, match='not an ihoi SDF weights file'):
        SDFObjectModel(foreign)
    mismatched = tmp_path / 'mismatched.pt'
    save_atomic({'format': FORMAT, 'model_config': SMALL.to_dict(),
                 'state_dict': {'x': torch.zeros(1)}}, mismatched)
    with pytest.raises(WeightsError, match='does not match'):
        SDFObjectModel(mismatched)


def test_weights_round_trip(tmp_path):
    torch.manual_seed(0)
    model = HandObjectSDF(SMALL)
    path = tmp_path / 'w.pt'
    save_atomic({'format': FORMAT, 'model_config': SMALL.to_dict(),
                 'state_dict': model.state_dict()}, path)
    loaded, _ = load_model(path)
    assert loaded.cfg == SMALL
    for a, b in zip(model.state_dict().values(), loaded.state_dict().values()):
        torch.testing.assert_close(a, b)


@pytest.mark.parametrize('bias, reason', [(0.2, 'positive everywhere'),
                                          (-0.2, 'negative everywhere')])
def test_constant_fields_give_no_mesh(bias, reason):
    model = HandObjectSDF(SMALL)
    with torch.no_grad():
        model.decoder.out.weight.zero_()
        model.decoder.out.bias.fill_(bias)
    mesh, status = SDFObjectModel(model=model).reconstruct(IMAGE, INTR, _hand())
    assert mesh is None and reason in status


class SphereModel(SDFObjectModel):
    """The object stage with an analytic sphere in place of the network's prediction."""

    def sdf_function(self, encoded):
        return lambda p: (np.linalg.norm(p - np.array([0.2, 0.0, -0.1]), axis=1) - 0.4
                          ).astype(np.float32)


@pytest.mark.parametrize('handedness', ['right', 'left'])
def test_mesh_is_in_the_camera_frame(handedness):
    hand = _hand(handedness)
    mesh, status = SphereModel(model=HandObjectSDF(SMALL)).reconstruct(IMAGE, INTR, hand)
    assert status == 'ok'
    w_centre = NORM_CENTER_W + NORM_HALF_SIZE_M * np.array([0.2, 0.0, -0.1])
    if handedness == 'left':
        w_centre = ZFLIP @ w_centre  # a left hand's wrist frame mirrors the right model's
    c_centre = hand.c_T_w[:3, :3] @ w_centre + hand.c_T_w[:3, 3]
    r = np.linalg.norm(mesh.c_vertices - c_centre, axis=1)
    assert np.abs(r - 0.4 * NORM_HALF_SIZE_M).max() < 2.0 / 64 * NORM_HALF_SIZE_M
    tri = mesh.c_vertices[mesh.faces].astype(np.float64)
    volume = np.einsum('ij,ij->i', tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() / 6
    assert volume > 0  # outward faces for both hands
    assert np.isfinite(mesh.c_vertices).all()


def test_left_hand_view_is_the_mirrored_right_hand():
    right = _hand('right')
    c_T_w_left = make_transform(MIRROR @ right.c_T_w[:3, :3] @ ZFLIP, MIRROR @ right.c_T_w[:3, 3])
    flipped = np.ascontiguousarray(IMAGE[:, ::-1])
    K_left = INTR.K.copy()
    K_left[0, 2] = INTR.width - INTR.cx  # the mirrored camera of the flipped image
    image, K, pose, mirrored = right_hand_view(flipped, K_left, _hand('left', c_T_w_left))
    assert mirrored
    np.testing.assert_array_equal(image, IMAGE)
    np.testing.assert_allclose(K, INTR.K)
    np.testing.assert_allclose(pose.c_T_w, right.c_T_w, atol=1e-12)


@pytest.mark.parametrize('handedness', ['right', 'left'])
def test_recompute_after_refinement_reuses_the_first_field(handedness):
    model = SphereModel(model=HandObjectSDF(SMALL))
    hand = _hand(handedness)
    first, status, field = model.reconstruct_with_field(IMAGE, INTR, hand)
    assert status == 'ok' and field.grid.shape == (65, 65, 65)
    again, status, _ = model.reconstruct_with_field(IMAGE, INTR, hand, previous=field)
    assert status == 'ok'  # the same field near the same surface: the same mesh
    np.testing.assert_allclose(again.c_vertices, first.c_vertices, atol=1e-6)
    np.testing.assert_array_equal(again.faces, first.faces)


def test_recompute_starts_afresh_when_the_surface_moved_away():
    class MovingBall(SDFObjectModel):  # a different ball on every encode-free query pass
        centres = iter([[0.2, 0.0, -0.1], [-0.5, 0.4, 0.3]])

        def sdf_function(self, encoded):
            c = np.array(next(self.centres))
            return lambda p: (np.linalg.norm(p - c, axis=1) - 0.2).astype(np.float32)

    model = MovingBall(model=HandObjectSDF(SMALL))
    hand = _hand('right')
    _, status, field = model.reconstruct_with_field(IMAGE, INTR, hand)
    model.centres = iter([[-0.5, 0.4, 0.3]] * 3)
    mesh, status, _ = model.reconstruct_with_field(IMAGE, INTR, hand, previous=field)
    assert status == 'ok'
    w_centre = NORM_CENTER_W + NORM_HALF_SIZE_M * np.array([-0.5, 0.4, 0.3])
    c_centre = hand.c_T_w[:3, :3] @ w_centre + hand.c_T_w[:3, 3]
    r = np.linalg.norm(mesh.c_vertices - c_centre, axis=1)
    assert np.abs(r - 0.2 * NORM_HALF_SIZE_M).max() < 2.0 / 64 * NORM_HALF_SIZE_M


@pytest.mark.parametrize('depth', [0.01, -0.3, float('nan')])
def test_a_hand_at_or_behind_the_camera_gives_no_mesh_and_says_why(depth):
    c_T_w = make_transform(np.eye(3), np.array([0.0, 0.0, depth]))
    mesh, status = SphereModel(model=HandObjectSDF(SMALL)).reconstruct(IMAGE, INTR,
                                                                       _hand(c_T_w=c_T_w))
    assert mesh is None and 'nearer than' in status


def test_a_crop_many_times_the_image_needs_no_box_sized_canvas():
    from ihoi_core.sdf import crop
    box = crop.CropBox(-50000, -50000, 100000)  # a 100k px box: a 30 GB canvas the direct way
    out = crop.crop_image(IMAGE, box, 64)
    assert out.shape == (64, 64, 3) and out[:31].max() == 0 and out[33:].max() == 0
    # Just above the threshold both paths agree up to the footprint's rounding.
    side = crop.MAX_SIDE_FACTOR * 320 + 64
    box = crop.CropBox(-side // 2, -side // 2, side)
    fast = crop.crop_image(IMAGE, box, 256).astype(int)
    canvas = np.zeros((side, side, 3), np.uint8)
    canvas[side // 2:side // 2 + 240, side // 2:side // 2 + 320] = IMAGE
    slow = crop.cv2.resize(canvas, (256, 256), interpolation=crop.cv2.INTER_AREA).astype(int)
    assert np.abs(fast.sum() - slow.sum()) < 0.5 * slow.sum()


def _small_model():
    torch.manual_seed(0)
    return HandObjectSDF(SMALL)


def test_compiled_query_pads_chunks_and_falls_back_to_eager(monkeypatch):
    """Where torch.compile cannot run, the compiled setting warns once and gives the eager
    values; every call it sees has the full chunk size (one static graph)."""
    model = _small_model()
    shapes = []

    def failing_compile(fn, dynamic):
        def compiled(n_points, features, hand):
            shapes.append(tuple(n_points.shape))
            raise RuntimeError('no C++ compiler')
        return compiled
    monkeypatch.setattr(torch, 'compile', failing_compile)
    eager = SDFObjectModel(model=model, config=InferenceConfig(chunk_size=256))
    compiled = SDFObjectModel(model=model, config=InferenceConfig(chunk_size=256,
                                                                  compile_query=True))
    encoded = eager.encode(IMAGE, INTR, _hand())
    points = np.random.default_rng(1).uniform(-1, 1, (100, 3)).astype(np.float32)
    with pytest.warns(RuntimeWarning, match='torch.compile'):
        values = compiled.sdf_function(encoded)(points)
    np.testing.assert_allclose(values, eager.sdf_function(encoded)(points), atol=1e-6)
    compiled.sdf_function(encoded)(points)  # eager from now on: no second warning, no compile
    assert shapes == [(1, 256, 3)]


def test_folded_and_module_queries_give_the_same_field():
    model = _small_model()
    for p in model.decoder.parameters():  # a field with a surface, not the initial constant
        torch.nn.init.normal_(p, 0.0, 0.3)
    folded = SDFObjectModel(model=model, config=InferenceConfig(folded_query=True))
    module = SDFObjectModel(model=model, config=InferenceConfig(folded_query=False))
    encoded = folded.encode(IMAGE, INTR, _hand())
    points = np.random.default_rng(2).uniform(-1, 1, (700, 3)).astype(np.float32)
    expected = module.sdf_function(encoded)(points)
    assert expected.std() > 0.05
    np.testing.assert_allclose(folded.sdf_function(encoded)(points), expected,
                               atol=1e-4 * np.abs(expected).max())
