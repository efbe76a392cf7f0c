"""VideoPipeline on a real Pipeline with a scripted detector and a noisy sphere object model."""
import threading
import time
from types import SimpleNamespace

import numpy as np
import pytest
from scipy.spatial import cKDTree

from ihoi_core.fusion import FusionConfig
from ihoi_core.hand_model import forward_kinematics_np
from ihoi_core.mediapipe_hands import HandDetection
from ihoi_core.pipeline import Pipeline, PipelineConfig
from ihoi_core.sdf.config import DecoderConfig, EncoderConfig, InferenceConfig, ModelConfig
from ihoi_core.sdf.network import HandObjectSDF
from ihoi_core.sdf.meshing import grid_axis
from ihoi_core.sdf.object_model import SDFObjectModel, grid_mesh
from ihoi_core.smoothing import SmoothingConfig
from ihoi_core.types import CameraIntrinsics, PipelineResult
from ihoi_core.video import FUSION_PENDING, VideoConfig, VideoPipeline

IMAGE = np.zeros((480, 640, 3), np.uint8)
RES = 17
SMALL = ModelConfig(EncoderConfig(crop_size=64, stem_channels=8, stage_channels=(8, 16, 16, 16),
                                  pixel_dim=4, global_dim=8), DecoderConfig(hidden=32))


class _Script:
    """A detector that reports the next frame's hands of a script."""

    def __init__(self, frames):
        self.frames = iter(frames)

    def detect(self, image_rgb):
        return next(self.frames)

    def close(self):
        pass


def _detection(handedness, offset_x, rng, noise_px=0.0):
    _, w_kp = forward_kinematics_np(np.zeros((15, 3)), 1.0)
    c_kp = w_kp @ np.array([[0, -1, 0], [-1, 0, 0], [0, 0, -1]]).T + [offset_x, 0.0, 0.5]
    uv = c_kp[:, :2] / c_kp[:, 2:] * 640 + [320, 240]
    if handedness == 'left':
        uv[:, 0] = 640 - uv[:, 0]
        c_kp[:, 0] *= -1
    uv = uv + rng.normal(0.0, noise_px, uv.shape)
    world = c_kp - c_kp.mean(0) + rng.normal(0.0, noise_px * 0.002, c_kp.shape)
    return HandDetection(uv, world, handedness, 0.95)


def _sphere_grid() -> np.ndarray:
    axis = grid_axis(RES)
    points = np.stack(np.meshgrid(axis, axis, axis, indexing='ij'), -1)
    return (np.linalg.norm(points, axis=-1) - 0.5).astype(np.float32)


class _NoisySphere:
    """Each call predicts a sphere grid plus fresh noise (the per-frame flicker)."""

    config = InferenceConfig()

    def __init__(self, rng):
        self.rng = rng
        self.grids = []

    def reconstruct_with_field(self, image_rgb, intrinsics, hand, previous=None):
        grid = _sphere_grid() + self.rng.normal(0.0, 0.03, (RES,) * 3).astype(np.float32)
        self.grids.append(grid)
        mirrored = hand.handedness == 'left'
        mesh, status = grid_mesh(grid, hand, mirrored, None)
        return mesh, status, SimpleNamespace(grid=grid, encoded=SimpleNamespace(mirrored=mirrored))

    def reconstruct(self, image_rgb, intrinsics, hand):
        return self.reconstruct_with_field(image_rgb, intrinsics, hand)[:2]

    def predict_grid(self, image_rgb, intrinsics, hand, depth_m=None):
        _, _, field = self.reconstruct_with_field(image_rgb, intrinsics, hand)
        return field.grid, field.encoded, 'ok'


def _video(frames, config=VideoConfig(), model=None):
    pipe = Pipeline(PipelineConfig(hand='all'), model, _Script(frames))
    return VideoPipeline(pipe, config)


def _jitter(series: np.ndarray) -> float:
    return float(np.sqrt((np.diff(series, 2, axis=0) ** 2).mean()))


def test_two_hands_keep_ids_and_the_smoothed_articulation_jitters_less():
    rng = np.random.default_rng(4)
    frames = [[_detection('right', 0.06, rng, 1.5), _detection('left', -0.06, rng, 1.5)]
              for _ in range(30)]
    raw = _video(frames, VideoConfig(smoothing=SmoothingConfig(enabled=False)))
    smooth = _video(frames)
    raw_art, smooth_art, raw_t, smooth_t = [], [], [], []
    for k in range(30):
        a, b = raw(IMAGE, None, k / 30.0), smooth(IMAGE, None, k / 30.0)
        assert sorted(h.track_id for h in a.hands) == [0, 1]
        assert {h.handedness: h.track_id for h in b.hands} == \
            {h.handedness: h.track_id for h in a.hands}
        raw_art.append(_right(a).articulation)
        smooth_art.append(_right(b).articulation)
        raw_t.append(_right(a).c_T_w[:3, 3])
        smooth_t.append(_right(b).c_T_w[:3, 3])
        assert 'video' in b.timings_ms
        for item in b.objects:
            assert item.hand in b.hands
    assert _jitter(np.array(smooth_art)) < 0.5 * _jitter(np.array(raw_art))
    assert _jitter(np.array(smooth_t)) < 0.5 * _jitter(np.array(raw_t))


def _right(result):
    return next(h for h in result.hands if h.handedness == 'right')


def test_the_fused_object_is_closer_to_the_sphere_than_each_frame():
    rng = np.random.default_rng(5)
    frames = [[_detection('right', 0.0, rng)] for _ in range(8)]
    model = _NoisySphere(rng)
    video = _video(frames, VideoConfig(fusion=FusionConfig(enabled=True, truncation=1.0)),
                   model)
    for k in range(8):
        result = video(IMAGE, None, k / 30.0)
        assert result.object_status == 'ok'
    truth = _sphere_grid()
    fused = video.states[0].fused
    assert fused.frames == 8
    near = np.abs(truth) < 0.2

    def error(grid):
        return np.abs(grid[near] - truth[near]).mean()
    assert error(fused.grid) < 0.5 * np.mean([error(g) for g in model.grids])


def test_a_time_jump_starts_new_tracks_and_fusion():
    rng = np.random.default_rng(6)
    frames = [[_detection('right', 0.0, rng)] for _ in range(4)]
    video = _video(frames, VideoConfig(fusion=FusionConfig(enabled=True)), _NoisySphere(rng))
    ids = [video(IMAGE, None, stamp).hands[0].track_id for stamp in (5.0, 5.033, 0.0, 0.033)]
    assert ids == [0, 0, 1, 1]
    assert list(video.states) == [1] and video.states[1].fused.frames == 2


def test_tracks_off_gives_the_per_image_results():
    rng = np.random.default_rng(7)
    video = _video([[_detection('right', 0.0, rng)]], VideoConfig(tracks=False))
    result = video(IMAGE, None, 0.0)
    assert result.hands[0].track_id is None and 'video' not in result.timings_ms


def test_a_side_flip_keeps_the_tracks_joint_filter_and_restarts_its_fusion():
    rng = np.random.default_rng(8)
    frames = [[_detection('right', 0.0, rng, 1.5)] for _ in range(10)]
    flipped = _detection('right', 0.0, rng, 1.5)
    frames.append([HandDetection(flipped.keypoints_2d, flipped.world_keypoints, 'left', 0.95)])
    raw = _video(frames, VideoConfig(smoothing=SmoothingConfig(enabled=False)))
    smooth = _video(frames, VideoConfig(fusion=FusionConfig(enabled=True)), _NoisySphere(rng))
    for k in range(11):
        a, b = raw(IMAGE, None, k / 30.0), smooth(IMAGE, None, k / 30.0)
        if k == 9:
            before = b.hands[0].articulation
    assert b.hands[0].handedness == 'left' and b.hands[0].track_id == 0
    # The flip's fit is filtered with the track's history, not passed through by a new filter.
    step = np.abs(b.hands[0].articulation - before).mean()
    assert step < 0.7 * np.abs(a.hands[0].articulation - before).mean()
    assert list(smooth.states) == [0]
    assert smooth.states[0].fused.resets == 1 and smooth.states[0].fused.frames == 1


class _SphereField(SDFObjectModel):
    """The real object stage with an analytic sphere in place of the network's field."""

    def sdf_function(self, encoded):
        return lambda p: (np.linalg.norm(p - np.array([0.2, 0.0, -0.1]), axis=1) - 0.4
                          ).astype(np.float32)


def test_fusing_without_the_per_frame_meshing_gives_the_per_frame_mesh():
    rng = np.random.default_rng(9)
    frames = [[_detection('right', 0.0, rng)] for _ in range(2)]
    model = _SphereField(model=HandObjectSDF(SMALL))
    video = _video(frames, VideoConfig(smoothing=SmoothingConfig(enabled=False),
                                       fusion=FusionConfig(enabled=True)), model)
    stage = video.pipeline(IMAGE, None)  # the pipeline alone: its object is left to fusion
    assert stage.objects[0].mesh is None and stage.objects[0].status == FUSION_PENDING
    video.recorder.take()
    result = video(IMAGE, None, 0.0)
    fused = result.objects[0].mesh
    hand = result.hands[0]
    per_frame, status = model.reconstruct(IMAGE, result.intrinsics, hand)
    assert status == 'ok' and result.object_status == 'ok'
    d_ab = cKDTree(per_frame.c_vertices).query(fused.c_vertices)[0]
    d_ba = cKDTree(fused.c_vertices).query(per_frame.c_vertices)[0]
    assert max(d_ab.max(), d_ba.max()) < 1e-4  # metres: the same surface
    assert abs(len(fused.c_vertices) - len(per_frame.c_vertices)) < 0.02 * len(
        per_frame.c_vertices)


def test_a_pipeline_reused_for_the_next_stream_keeps_one_recorder_and_fuses_afresh():
    rng = np.random.default_rng(9)
    detection = _detection('right', 0.0, rng)
    model = _SphereField(model=HandObjectSDF(SMALL))
    config = VideoConfig(smoothing=SmoothingConfig(enabled=False),
                         fusion=FusionConfig(enabled=True))
    first = _video([[detection]] * 4, config, model)
    meshes = [first(IMAGE, None, t / 30).objects[0].mesh for t in range(2)]
    second = VideoPipeline(first.pipeline, config)  # ihoi batch's next bag, same pipeline
    assert second.pipeline.object_model is first.recorder  # not a recorder of a recorder
    assert second.pipeline.object_model.model is model
    again = [second(IMAGE, None, t / 30).objects[0].mesh for t in range(2)]
    for mesh, repeat in zip(meshes, again):  # the new stream starts from its own first frame
        np.testing.assert_allclose(repeat.c_vertices, mesh.c_vertices, atol=1e-6)


def test_the_smoothed_hand_still_says_that_the_depth_placed_it():
    from ihoi_core.depth import DepthImage
    rng = np.random.default_rng(5)
    frames = [[_detection('right', 0.0, rng, 1.0)] for _ in range(3)]
    depth = DepthImage(np.full((480, 640), 0.5, np.float32))  # a wall at the hand's distance
    plain, smooth = _video(frames), _video(frames)
    for k in range(3):
        assert [h.depth_used for h in plain.pipeline(IMAGE, None, depth=depth).hands] == [True]
        assert [h.depth_used for h in smooth(IMAGE, None, k / 30.0, depth=depth).hands] == [True]


class _GatedSphere(_NoisySphere):
    """The noisy sphere, each object stage waiting for a permit from the test."""

    def __init__(self, rng, failing=False):
        super().__init__(rng)
        self.permits = threading.Semaphore(1)  # the first frame's object may run
        self.failing = failing

    def reconstruct_with_field(self, image_rgb, intrinsics, hand, previous=None):
        assert self.permits.acquire(timeout=10.0)
        if self.failing:
            raise RuntimeError('out of memory')
        return super().reconstruct_with_field(image_rgb, intrinsics, hand, previous)


def _wait_until(condition, timeout_s=10.0):
    deadline = time.monotonic() + timeout_s
    while not condition() and time.monotonic() < deadline:
        time.sleep(0.01)
    assert condition()


def _w_vertices(item):
    w_T_c = np.linalg.inv(item.hand.c_T_w)
    return item.mesh.c_vertices @ w_T_c[:3, :3].T + w_T_c[:3, 3]


def test_async_objects_come_from_the_object_thread_moved_with_the_newest_hand():
    rng = np.random.default_rng(10)
    frames = [[_detection('right', 0.01 * k, rng)] for k in range(3)]
    model = _GatedSphere(rng)
    config = VideoConfig(smoothing=SmoothingConfig(enabled=False),
                         fusion=FusionConfig(enabled=False), object_async=True)
    video = _video(frames, config, model)
    first = video(IMAGE, None, 0.0)  # a new track: waits for its own object
    assert first.objects[0].status == 'ok' and 'object_wait' in first.timings_ms
    second = video(IMAGE, None, 0.1)  # its object is held back: the first's, moved
    assert 'object_wait' not in second.timings_ms
    assert second.timings_ms['object_age'] == pytest.approx(100.0)
    np.testing.assert_allclose(_w_vertices(second.objects[0]), _w_vertices(first.objects[0]),
                               atol=1e-5)
    shift = second.objects[0].mesh.c_vertices - first.objects[0].mesh.c_vertices
    np.testing.assert_allclose(shift, np.broadcast_to(
        second.hands[0].c_T_w[:3, 3] - first.hands[0].c_T_w[:3, 3], shift.shape), atol=1e-5)
    model.permits.release()
    _wait_until(lambda: video.states[0].mesh_stamp_s == 0.1)
    third = video(IMAGE, None, 0.2)
    assert third.timings_ms['object_age'] == pytest.approx(100.0)
    assert 'object_async' in third.timings_ms and len(model.grids) == 2
    model.permits.release()
    assert video.close()


def test_async_fusion_adds_each_object_the_thread_ran():
    rng = np.random.default_rng(11)
    frames = [[_detection('right', 0.0, rng)] for _ in range(4)]
    model = _GatedSphere(rng)
    video = _video(frames, VideoConfig(fusion=FusionConfig(enabled=True), object_async=True),
                   model)
    for k in range(4):
        result = video(IMAGE, None, k / 30.0)
        assert result.objects[0].mesh is not None
        model.permits.release()
        _wait_until(lambda: video.states[0].mesh_stamp_s == k / 30.0)
    assert video.states[0].fused.frames == 4
    assert video.close()


def test_async_a_failing_object_stage_is_reported_and_the_hands_keep_coming():
    rng = np.random.default_rng(12)
    frames = [[_detection('right', 0.0, rng)] for _ in range(2)]
    model = _GatedSphere(rng, failing=True)
    video = _video(frames, VideoConfig(fusion=FusionConfig(enabled=False), object_async=True),
                   model)
    first = video(IMAGE, None, 0.0)
    assert first.objects[0].mesh is None and first.objects[0].status == 'object stage failed'
    second = video(IMAGE, None, 0.033)
    assert second.hands and any('out of memory' in p for p in second.problems)
    model.permits.release()
    assert video.close()


def test_async_is_off_for_a_stand_in_pipeline():
    def stand_in(image_rgb, intrinsics):
        return PipelineResult(CameraIntrinsics.default_for(640, 480))
    video = VideoPipeline(stand_in, VideoConfig(object_async=True))
    assert video(IMAGE, None, 0.0).hands == [] and video.close()
