import numpy as np
import pytest
from core_fakes import KnownHands

from ihoi_core.hand_model import forward_kinematics_np
from ihoi_core.mediapipe_hands import HandDetection
from ihoi_core.pipeline import Pipeline, PipelineConfig, choose_hand, validate_image
from ihoi_core.types import CameraIntrinsics, InputError, ObjectMesh


def _detection(handedness, offset_x, size):
    _, w_kp = forward_kinematics_np(np.zeros((15, 3)), size)
    c_kp = w_kp @ np.array([[0, -1, 0], [-1, 0, 0], [0, 0, -1]]).T + [offset_x, 0.0, 0.5]
    uv = c_kp[:, :2] / c_kp[:, 2:] * 640 + [320, 240]
    if handedness == 'left':
        uv[:, 0] = 640 - uv[:, 0]
        c_kp[:, 0] *= -1
    return HandDetection(uv, c_kp - c_kp.mean(0), handedness, 0.9)


class _Sphere:
    """A 4 cm ball just under the palm of the first hand it is given, fixed in the camera."""

    def __init__(self):
        self.c_centre = None
        self.calls = []

    def reconstruct(self, image_rgb, intrinsics, hand):
        self.calls.append(hand.articulation.copy())
        return ObjectMesh(hand.c_keypoints[:3].astype(np.float32), np.array([[0, 1, 2]])), 'ok'

    def reconstruct_with_field(self, image_rgb, intrinsics, hand, previous=None):
        import torch
        if self.c_centre is None:
            self.c_centre = torch.tensor(hand.c_T_w[:3, :3] @ [0.075, 0.0, -0.06]
                                         + hand.c_T_w[:3, 3], dtype=torch.float32)
        mesh, status = self.reconstruct(image_rgb, intrinsics, hand)
        return mesh, status, lambda c_points: (c_points - self.c_centre).norm(dim=-1) - 0.04


@pytest.mark.parametrize('policy,expected', [('largest', 'left'), ('right', 'right'),
                                              ('left', 'left'), ('all', 'left')])
def test_hand_choice(policy, expected):
    dets = [_detection('right', 0.05, 0.9), _detection('left', -0.05, 1.2)]
    sphere = _Sphere()
    pipe = Pipeline(PipelineConfig(hand=policy), sphere, KnownHands(dets))
    result = pipe(np.zeros((480, 640, 3), np.uint8))
    assert len(result.hands) == 2 and result.hand.handedness == expected
    assert result.object_status == 'ok' and result.object_mesh is not None
    assert set(result.timings_ms) == {'detect', 'fit', 'object', 'total'}
    assert len(sphere.calls) == (2 if policy == 'all' else 1)
    assert len(result.other_objects) == (1 if policy == 'all' else 0)


def test_every_hand_gets_its_own_object_with_policy_all():
    dets = [_detection('right', 0.05, 0.9), _detection('left', -0.05, 1.2),
            _detection('right', 0.0, 1.0)]
    result = Pipeline(PipelineConfig(hand='all'), _Sphere(), KnownHands(dets))(
        np.zeros((480, 640, 3), np.uint8))
    items = result.objects
    assert [item.hand.box_size_px for item in items] == sorted(
        (h.box_size_px for h in result.hands), reverse=True)  # largest first
    assert items[0].hand is result.hand and len({id(item.hand) for item in items}) == 3
    for item in items:  # each mesh is built from its own hand (the fake puts it on its wrist)
        assert item.status == 'ok'
        np.testing.assert_allclose(item.mesh.c_vertices, item.hand.c_keypoints[:3], atol=1e-6)
    hands_only = Pipeline(PipelineConfig(hand='all'), None, KnownHands(dets))(
        np.zeros((480, 640, 3), np.uint8))
    assert [(item.mesh, item.status) for item in hands_only.objects] == \
        [(None, 'no object model')] * 3


def test_left_hand_mesh_is_a_proper_left_hand():
    pipe = Pipeline(PipelineConfig(), None, KnownHands([_detection('left', 0.0, 1.0)]))
    hand = pipe(np.zeros((480, 640, 3), np.uint8)).hand
    assert hand.handedness == 'left' and hand.reprojection_error_px < 1.0
    assert np.linalg.det(hand.c_T_w[:3, :3]) == pytest.approx(1.0)
    import trimesh
    mesh = trimesh.Trimesh(hand.c_mesh_vertices, hand.mesh_faces, process=False)
    assert mesh.volume > 0  # outward normals survive mirroring
    # A left hand, back to the camera, fingers up: its thumb is on the image's right.
    assert hand.c_keypoints[4, 0] > hand.c_keypoints[20, 0]
    for tip in (4, 8, 12, 16, 20):  # the mirrored mesh wraps the mirrored keypoints
        assert np.linalg.norm(hand.c_mesh_vertices - hand.c_keypoints[tip], axis=1).min() < 0.012


def test_no_hand_means_no_object():
    pipe = Pipeline(PipelineConfig(), _Sphere(), KnownHands([]))
    result = pipe(np.zeros((48, 64, 3), np.uint8))
    assert result.hand is None and result.object_mesh is None and result.object_status == 'no hand'


@pytest.mark.parametrize('image,message', [
    (np.zeros((0, 10, 3), np.uint8), 'empty'),
    (np.zeros((10, 10), np.uint8), 'shape'),
    (np.zeros((10, 10, 3), np.float32), 'uint8'),
    (np.zeros((5000, 5000, 3), np.uint8), 'exceeds'),
    ('not an image', 'numpy'),
])
def test_bad_images_raise_input_error(image, message):
    with pytest.raises(InputError, match=message):
        validate_image(image, 4096 * 4096)


def test_bad_intrinsics_raise_input_error():
    pipe = Pipeline(PipelineConfig(), None, KnownHands([]))
    bad = CameraIntrinsics(float('nan'), 500.0, 320.0, 240.0, 640, 480)
    with pytest.raises(InputError, match='non-finite'):
        pipe(np.zeros((480, 640, 3), np.uint8), bad)


def test_intrinsics_follow_a_resized_image():
    pipe = Pipeline(PipelineConfig(), None, KnownHands([]))
    result = pipe(np.zeros((240, 320, 3), np.uint8), CameraIntrinsics(600, 600, 320, 240, 640, 480))
    assert (result.intrinsics.fx, result.intrinsics.cx) == (300.0, 160.0)


def test_choose_hand_empty():
    assert choose_hand([], 'largest') is None


def test_unsure_handedness_is_decided_by_the_fit():
    wrong = _detection('right', 0.0, 1.0)
    wrong.handedness, wrong.score = 'left', 0.55  # MediaPipe unsure and wrong
    pipe = Pipeline(PipelineConfig(), None, KnownHands([wrong]))
    hand = pipe(np.zeros((480, 640, 3), np.uint8)).hand
    assert hand.handedness == 'right' and hand.score == pytest.approx(0.45)
    sure = _detection('right', 0.0, 1.0)
    sure.handedness, sure.score = 'left', 0.95  # confident: taken as it is
    pipe = Pipeline(PipelineConfig(), None, KnownHands([sure]))
    hand = pipe(np.zeros((480, 640, 3), np.uint8)).hand
    assert hand.handedness == 'left'


def test_refinement_moves_fingers_out_of_the_object_and_recomputes_it():
    det = _detection('right', 0.0, 1.0)
    art = np.zeros((15, 3))
    art[[0, 1, 3, 4, 6, 7, 9, 10], 1] = 0.9  # fingers curled into the ball under the palm
    _, w_kp = forward_kinematics_np(art)
    c_R_w = np.array([[0, -1, 0], [-1, 0, 0], [0, 0, -1]])
    c_kp = w_kp @ c_R_w.T + [0.0, 0.0, 0.5]
    det.keypoints_2d = c_kp[:, :2] / c_kp[:, 2:] * 640 + [320, 240]
    det.world_keypoints = c_kp - c_kp.mean(0)
    sphere = _Sphere()
    config = PipelineConfig(refine=True)
    result = Pipeline(config, sphere, KnownHands([det]))(np.zeros((480, 640, 3), np.uint8))
    assert 'refine' in result.timings_ms and len(sphere.calls) == 2  # recomputed once
    before, after = sphere.calls
    np.testing.assert_allclose(after, result.hand.articulation)
    assert not np.allclose(before, after)
    import torch
    from ihoi_core.hand_mesh import hand_mesh

    def deepest(articulation):
        w_v = hand_mesh().pose_np(articulation)
        c_v = torch.tensor(w_v @ c_R_w.T + [0.0, 0.0, 0.5], dtype=torch.float32)
        return float(-((c_v - sphere.c_centre).norm(dim=-1) - 0.04).min())

    assert deepest(after) < 0.7 * deepest(before)
    # Still on the detected hand. Leaving this 9 mm deep ball moves the fingertips by about
    # 11 px at 0.5 m; the shipped weights (penetration 30, keypoints 0.3, tuned on the learned
    # fields, whose overlaps are 1-2 mm deep) take the hand 4 mm clear of it, 16 px from the
    # detection (the hand is 146 px across). The old weights (1, 1) left it 5 mm inside, 2 px
    # from the detection; this bound was 8 px then.
    assert deepest(after) < 0.0
    assert result.hand.reprojection_error_px < 20.0


def test_pipeline_settings_defaults_give_the_default_config():
    from ihoi_core.settings import PipelineSettings
    assert PipelineSettings().pipeline_config() == PipelineConfig()


def test_cli_flags_give_pipeline_settings():
    from ihoi_core.cli import make_parser, pipeline_settings
    from ihoi_core.settings import PipelineSettings
    args = make_parser().parse_args(['bench', '--hand', 'left', '--max-hands', '1', '--tracking',
                                     '--refine', '--refine-iterations', '3', '--hand-length-m',
                                     '0.18', '--checkpoint', 'none', '--mesh-resolution', '32'])
    assert pipeline_settings(args) == PipelineSettings(
        hand='left', checkpoint='none', mesh_resolution=32, refine=True, refine_iterations=3,
        hand_length_m=0.18, max_hands=1, tracking=True)
    args = make_parser().parse_args(['reconstruct', 'a.png', '-o', 'out'])  # no detector flags
    assert pipeline_settings(args) == PipelineSettings()


def test_refinement_is_warmed_up_at_start_only_when_it_will_run(monkeypatch):
    import ihoi_core.pipeline as pipeline_module
    calls = []
    monkeypatch.setattr(pipeline_module, 'warm_up_refinement', calls.append)
    Pipeline(PipelineConfig(refine=True), _Sphere(), KnownHands([]))
    assert len(calls) == 1
    Pipeline(PipelineConfig(refine=False), _Sphere(), KnownHands([]))
    Pipeline(PipelineConfig(refine=True), None, KnownHands([]))  # hands only: never refines
    assert len(calls) == 1


def test_refinement_warm_up_runs_on_its_own():
    from ihoi_core.hand_mesh import hand_mesh
    from ihoi_core.refine import warm_up_refinement
    warm_up_refinement(hand_mesh())


class _FailsForSmallHands(_Sphere):
    """The sphere model, but it raises for hands smaller than 250 px (and its field raises in
    refinement when `field_fails`)."""

    def __init__(self, field_fails=False):
        super().__init__()
        self.field_fails = field_fails

    def reconstruct(self, image_rgb, intrinsics, hand):
        if hand.box_size_px < 250:
            raise RuntimeError('boom')
        return super().reconstruct(image_rgb, intrinsics, hand)

    def reconstruct_with_field(self, image_rgb, intrinsics, hand, previous=None):
        mesh, status, field = super().reconstruct_with_field(image_rgb, intrinsics, hand, previous)
        if not self.field_fails:
            return mesh, status, field
        return mesh, status, lambda c_points: field(c_points) * float('nan') + 1 / 0


def test_a_failing_object_stage_costs_that_hand_only():
    dets = [_detection('right', 0.05, 0.9), _detection('left', -0.05, 1.2)]
    sizes = Pipeline(PipelineConfig(), None, KnownHands(dets))(np.zeros((480, 640, 3), np.uint8))
    assert min(h.box_size_px for h in sizes.hands) < 250 < max(h.box_size_px for h in sizes.hands)
    result = Pipeline(PipelineConfig(hand='all'), _FailsForSmallHands(), KnownHands(dets))(
        np.zeros((480, 640, 3), np.uint8))
    assert result.object_status == 'ok' and result.object_mesh is not None  # the large hand
    (other,) = result.other_objects
    assert other.mesh is None and other.status == 'object stage failed'
    assert result.problems == ['right hand: object stage failed: RuntimeError: boom']
    refined = Pipeline(PipelineConfig(hand='largest', refine=True),
                       _FailsForSmallHands(field_fails=True), KnownHands(dets))(
        np.zeros((480, 640, 3), np.uint8))
    assert refined.object_status == 'ok' and 'refine' not in refined.timings_ms
    assert refined.problems == ['left hand: refinement failed, unrefined hand kept: '
                                'ZeroDivisionError: division by zero']
