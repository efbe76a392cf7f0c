"""The pipeline over a video stream: track ids, smoothed hands and the fused object per track.

`VideoPipeline` wraps a (stateless, per-image) Pipeline and keeps the state of ONE camera
stream: the hand tracker, one smoother and one fused object per track. Frames must come in stamp
order; a stamp going backwards or a long gap (a looping bag) starts afresh.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np

from ihoi_core.fusion import FusedObject, FusionConfig
from ihoi_core.geometry import invert_transform
from ihoi_core.hand_fit import HandFit, posed_keypoints, reprojection_error
from ihoi_core.smoothing import HandSmoother, SmoothingConfig
from ihoi_core.tracking import HandTracker, TrackerConfig
from ihoi_core.types import (CameraIntrinsics, HandObject, HandResult, ObjectMesh,
                             PipelineResult)

_MIN_DT_S = 1e-3  # frames with the same stamp are filtered as 1 ms apart
FUSION_PENDING = 'fusion pending'  # GridRecorder's status: the mesh comes from the fused grid


@dataclass(frozen=True)
class VideoConfig:
    """What the video layer does on top of the per-image pipeline."""

    tracks: bool = True  # False: no track ids, smoothing or fusion (the per-image results)
    tracker: TrackerConfig = field(default_factory=TrackerConfig)
    smoothing: SmoothingConfig = field(default_factory=SmoothingConfig)
    fusion: FusionConfig = field(default_factory=FusionConfig)


class GridRecorder:
    """An object model that keeps each hand's SDF grid of this frame (the fusion's input),
    keyed by the hand object's id, and leaves the meshing to the fusion: `reconstruct` returns
    no mesh (status FUSION_PENDING), as the fused grid is meshed instead."""

    def __init__(self, model):
        self.model = model
        self.grids: dict[int, tuple[np.ndarray, bool]] = {}  # id(hand) -> (grid, mirrored)

    def reconstruct(self, image_rgb, intrinsics, hand, depth_m=None):
        grid, encoded, status = self.model.predict_grid(image_rgb, intrinsics, hand, depth_m)
        if grid is None:
            return None, status
        self.grids[id(hand)] = (grid, encoded.mirrored)
        return None, FUSION_PENDING

    def reconstruct_with_field(self, image_rgb, intrinsics, hand, previous=None, **depth_kw):
        """With refinement: the field (and so the mesh) of each frame is needed anyway."""
        mesh, status, sdf = self.model.reconstruct_with_field(image_rgb, intrinsics, hand,
                                                              previous, **depth_kw)
        if sdf is not None:
            self.grids[id(hand)] = (sdf.grid, sdf.encoded.mirrored)
        return mesh, status, sdf

    def take(self) -> dict[int, tuple[np.ndarray, bool]]:
        grids, self.grids = self.grids, {}
        return grids

    def __getattr__(self, name):  # warm_up, config, ...
        return getattr(self.model, name)


@dataclass
class _TrackState:
    """One track's filters and fused object. MediaPipe flips a hand's side now and then (a
    left fit's c_T_w maps the mirrored wrist frame): the joint angles, scale and wrist position
    stay filtered across a flip; the wrist rotation and the fused object restart."""

    side: str
    smoother: HandSmoother
    fused: FusedObject
    last_stamp_s: float
    mesh: ObjectMesh | None = None  # the fused grid's last mesh, camera frame ...
    mesh_c_T_w: np.ndarray | None = None  # ... with the hand at this pose
    mesh_status: str = ''
    mesh_grasp: int = -1  # the fused object's `resets` and `revision` when it was meshed
    mesh_revision: int = -1
    frames_since_mesh: int = 0


class VideoPipeline:
    """Pipeline + per-stream state. Call with each frame and its stamp (seconds).

    `pipeline`: ihoi_core's Pipeline, or any callable (image_rgb, intrinsics) -> PipelineResult;
    one without `hand_result` (a stand-in) gets track ids only, without smoothing or fusion.
    """

    def __init__(self, pipeline, config: VideoConfig = VideoConfig()):
        self.pipeline = pipeline
        self.config = config
        self.tracker = HandTracker(config.tracker)
        self.states: dict[int, _TrackState] = {}  # by track id
        self.recorder = None
        self.can_smooth = hasattr(pipeline, 'hand_result')
        model = getattr(pipeline, 'object_model', None)
        if (self.can_smooth and config.tracks and config.fusion.enabled and model is not None
                and hasattr(model, 'predict_grid')):
            # A pipeline reused for another stream (ihoi batch's next bag) keeps its recorder.
            self.recorder = model if isinstance(model, GridRecorder) else GridRecorder(model)
            self.recorder.take()
            pipeline.object_model = self.recorder

    def __call__(self, image_rgb: np.ndarray, intrinsics: CameraIntrinsics | None = None,
                 stamp_s: float = 0.0, **depth_kw) -> PipelineResult:
        """The pipeline's result on this frame (depth_kw: its aligned `depth`, if any), with
        track ids, smoothing and fusion applied."""
        result = self.pipeline(image_rgb, intrinsics, **depth_kw)
        grids = self.recorder.take() if self.recorder is not None else {}
        if not self.config.tracks:
            return result
        start = time.perf_counter()
        self.update(result, stamp_s, grids)
        timings = result.timings_ms
        timings['video'] = (time.perf_counter() - start) * 1000.0
        timings['total'] = timings.get('total', 0.0) + timings['video']
        return result

    def reset(self) -> None:
        """Forget every track (e.g. the stream restarted)."""
        self.tracker.reset()
        self.states.clear()

    def update(self, result: PipelineResult, stamp_s: float,
               grids: dict[int, tuple[np.ndarray, bool]]) -> None:
        """Give `result`'s hands their track ids, smooth them and fuse their objects (in place)."""
        assignment = self.tracker.update(result.hands, stamp_s)
        if assignment.reset:
            self.states.clear()
        for track_id in assignment.ended:
            self.states.pop(track_id, None)
        new_hands = {}
        for hand, track_id, new in zip(result.hands, assignment.track_ids, assignment.new):
            state = self.states.get(track_id)
            if new or state is None:
                state = _TrackState(hand.handedness, HandSmoother(self.config.smoothing),
                                    FusedObject(self.config.fusion), stamp_s)
                self.states[track_id] = state
            elif state.side != hand.handedness:
                state.side = hand.handedness
                state.smoother.restart_rotation()
                state.fused.reset()
                state.mesh = None
            new_hands[id(hand)] = self._smoothed(hand, track_id, state, stamp_s,
                                                 result.intrinsics)
            state.last_stamp_s = stamp_s
        result.objects = [self._object(item, new_hands[id(item.hand)], grids.get(id(item.hand)))
                          for item in result.objects]
        result.hands = [new_hands[id(hand)] for hand in result.hands]

    def _smoothed(self, hand: HandResult, track_id: int, state: _TrackState, stamp_s: float,
                  intrinsics: CameraIntrinsics) -> HandResult:
        if not (self.config.smoothing.enabled and self.can_smooth):
            return replace(hand, track_id=track_id)
        dt_s = max(stamp_s - state.last_stamp_s, _MIN_DT_S)
        articulation, scale, c_T_w = state.smoother(hand.articulation, hand.scale, hand.c_T_w,
                                                    dt_s)
        left = hand.handedness == 'left'
        c_keypoints = posed_keypoints(articulation, scale, c_T_w, left)
        fit = HandFit(articulation, scale, c_T_w, c_keypoints,
                      reprojection_error(intrinsics, c_keypoints, hand.keypoints_2d))
        smoothed = self.pipeline.hand_result(hand.handedness, hand.score, hand.keypoints_2d, fit,
                                             hand.depth_used)
        return replace(smoothed, track_id=track_id)

    def _object(self, item: HandObject, hand: HandResult,
                grid: tuple[np.ndarray, bool] | None) -> HandObject:
        """The object of `item` for the smoothed `hand`: fused when a grid was recorded, else
        the per-frame mesh moved with the hand."""
        if grid is None or not self.config.fusion.enabled:
            return HandObject(hand, _moved(item.mesh, item.hand.c_T_w, hand.c_T_w), item.status)
        state = self.states[hand.track_id]
        grid_values, mirrored = grid
        fused = state.fused.add(grid_values, hand.articulation, hand.score)
        new_grasp = state.mesh is None or state.mesh_grasp != state.fused.resets
        due = (state.mesh_revision != state.fused.revision
               and state.frames_since_mesh + 1 >= self.config.fusion.mesh_every)
        if new_grasp or due:
            from ihoi_core.sdf.object_model import grid_mesh
            max_gap = self.recorder.model.config.max_gap_to_hand_m
            state.mesh, state.mesh_status = grid_mesh(fused, hand, mirrored, max_gap)
            state.mesh_c_T_w = np.asarray(hand.c_T_w, np.float64)
            state.mesh_grasp, state.mesh_revision = state.fused.resets, state.fused.revision
            state.frames_since_mesh = 0
            return HandObject(hand, state.mesh, state.mesh_status)
        state.frames_since_mesh += 1
        return HandObject(hand, _moved(state.mesh, state.mesh_c_T_w, hand.c_T_w),
                          state.mesh_status)


def _moved(mesh: ObjectMesh | None, c_T_w_old: np.ndarray, c_T_w_new: np.ndarray
           ) -> ObjectMesh | None:
    """A camera-frame mesh that was attached to a hand at c_T_w_old, with the hand at c_T_w_new."""
    if mesh is None:
        return None
    new_T_old = np.asarray(c_T_w_new) @ invert_transform(np.asarray(c_T_w_old, np.float64))
    c_verts = mesh.c_vertices @ new_T_old[:3, :3].T + new_T_old[:3, 3]
    return ObjectMesh(c_verts.astype(np.float32), mesh.faces)
