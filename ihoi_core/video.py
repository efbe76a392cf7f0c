"""The pipeline over a video stream: track ids, smoothed hands and the fused object per track.

`VideoPipeline` wraps a (stateless, per-image) Pipeline and keeps the state of ONE camera
stream: the hand tracker, one smoother and one fused object per track. Frames must come in stamp
order; a stamp going backwards or a long gap (a looping bag) starts afresh.

With `object_async` the object stage runs on a thread of its own: a frame is answered after its
hands, with the latest object of each track moved with the hand (its shape up to one object
stage old; its pose the frame's own). A new track's first frame waits for its own object, so
single images and sparse frames are answered complete.
"""
from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field, replace

import numpy as np

from ihoi_core.fusion import FusedObject, FusionConfig
from ihoi_core.geometry import invert_transform
from ihoi_core.hand_fit import HandFit, posed_keypoints, reprojection_error
from ihoi_core.overlap import Overlapped
from ihoi_core.pipeline import object_hands
from ihoi_core.smoothing import HandSmoother, SmoothingConfig
from ihoi_core.tracking import HandTracker, TrackerConfig
from ihoi_core.types import (CameraIntrinsics, HandObject, HandResult, ObjectMesh,
                             PipelineResult)

_MIN_DT_S = 1e-3  # frames with the same stamp are filtered as 1 ms apart
FUSION_PENDING = 'fusion pending'  # GridRecorder's status: the mesh comes from the fused grid
OBJECT_PENDING = 'object pending'  # object_async: the track's first object is still running
FIRST_OBJECT_WAIT_S = 2.0  # object_async: a new track's first frame waits this long for its object


@dataclass(frozen=True)
class VideoConfig:
    """What the video layer does on top of the per-image pipeline."""

    tracks: bool = True  # False: no track ids, smoothing or fusion (the per-image results)
    tracker: TrackerConfig = field(default_factory=TrackerConfig)
    smoothing: SmoothingConfig = field(default_factory=SmoothingConfig)
    fusion: FusionConfig = field(default_factory=FusionConfig)
    # The object stage on its own thread (needs tracks): frames wait for their hands only.
    object_async: bool = False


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
    mesh_stamp_s: float | None = None  # the stamp of the frame the mesh's shape came from


class VideoPipeline:
    """Pipeline + per-stream state. Call with each frame and its stamp (seconds).

    `pipeline`: ihoi_core's Pipeline, or any callable (image_rgb, intrinsics) -> PipelineResult;
    one without `hand_result` (a stand-in) gets track ids only, without smoothing or fusion, and
    runs its objects in order whatever `object_async`.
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
        self._lock = threading.Lock()  # the track states, shared with the object thread
        self._object_done = threading.Condition(self._lock)
        self._late_problems: list[str] = []  # the object thread's, reported with the next frame
        self._object_ms: float | None = None  # the object thread's last run
        self._objects = None
        if (config.object_async and config.tracks and self.can_smooth
                and hasattr(pipeline, 'hands')):
            self._objects = Overlapped(lambda item: item, self._finish_objects,
                                       on_error=self._object_failed, name='ihoi_objects')

    def __call__(self, image_rgb: np.ndarray, intrinsics: CameraIntrinsics | None = None,
                 stamp_s: float = 0.0, **depth_kw) -> PipelineResult:
        """The pipeline's result on this frame (depth_kw: its aligned `depth`, if any), with
        track ids, smoothing and fusion applied."""
        if self._objects is not None:
            return self._hands_now(image_rgb, intrinsics, stamp_s, depth_kw)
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

    def _hands_now(self, image_rgb, intrinsics, stamp_s: float, depth_kw: dict
                   ) -> PipelineResult:
        """object_async: this frame's hands with the latest objects; its objects queued."""
        stage = self.pipeline.hands(image_rgb, intrinsics, **depth_kw)
        result = stage.result
        # The object thread completes a result of its own (Pipeline.objects writes into it).
        own = PipelineResult(result.intrinsics, list(result.hands),
                             depth_status=result.depth_status)
        start = time.perf_counter()
        with self._lock:
            self.update(result, stamp_s, {})
            tracks = [(hand, self.states[hand.track_id]) for hand in result.hands]
            result.problems.extend(self._late_problems)
            self._late_problems.clear()
            object_ms = self._object_ms
        self._objects((replace(stage, result=own), tracks, stamp_s))
        timings = result.timings_ms
        timings['video'] = (time.perf_counter() - start) * 1000.0
        self._wait_for_first_objects(result, tracks)
        timings['total'] = sum(timings.values())
        if object_ms is not None:
            timings['object_async'] = object_ms
        ages = [stamp_s - s.mesh_stamp_s for _, s in tracks if s.mesh_stamp_s is not None]
        if ages:
            timings['object_age'] = min(ages) * 1000.0
        return result

    def _wait_for_first_objects(self, result: PipelineResult, tracks: list) -> None:
        """New tracks' objects: wait (FIRST_OBJECT_WAIT_S at most) for the object thread to
        give this frame's, then answer with them."""
        pending = {id(item.hand) for item in result.objects if item.status == OBJECT_PENDING}
        new = [state for hand, state in tracks if id(hand) in pending]
        if not new:
            return
        start = time.perf_counter()
        with self._object_done:
            self._object_done.wait_for(lambda: all(s.mesh_stamp_s is not None for s in new),
                                       FIRST_OBJECT_WAIT_S)
            hands = object_hands(result.hands, self.pipeline.config.hand)
            result.objects = [self._latest_object(hand) for hand in hands]
        result.timings_ms['object_wait'] = (time.perf_counter() - start) * 1000.0

    def _finish_objects(self, item) -> None:
        """The object thread: one frame's objects (torch), then each track's latest object."""
        stage, tracks, stamp_s = item  # tracks: (smoothed hand, its state) per stage hand
        start = time.perf_counter()
        result = self.pipeline.objects(stage)
        grids = self.recorder.take() if self.recorder is not None else {}
        with self._lock:
            self._object_ms = (time.perf_counter() - start) * 1000.0
            self._late_problems.extend(result.problems)
            for obj in result.objects:
                # a refined hand took its unrefined one's place in result.hands
                index = next(i for i, h in enumerate(result.hands) if h is obj.hand)
                hand, state = tracks[index]
                if self.states.get(hand.track_id) is not state:
                    continue  # the track ended or restarted meanwhile
                grid = grids.get(id(obj.hand))
                if grid is not None and self.config.fusion.enabled:
                    # meshed every run: off the frames' path, and the newest shape
                    self._object(obj, hand, grid, mesh_every=1)  # keeps it in `state`
                else:
                    state.mesh = _moved(obj.mesh, obj.hand.c_T_w, hand.c_T_w)
                    state.mesh_c_T_w = np.asarray(hand.c_T_w, np.float64)
                    state.mesh_status = obj.status
                state.mesh_stamp_s = stamp_s
            self._object_done.notify_all()

    def _object_failed(self, error: BaseException) -> None:
        with self._lock:
            self._late_problems.append(f'object stage failed: {type(error).__name__}: {error}')
            self._object_done.notify_all()

    def close(self, timeout_s: float = 2.0) -> bool:
        """Stop the object thread (object_async) after its running frame; True when it ended."""
        return self._objects.close(timeout_s) if self._objects is not None else True

    def reset(self) -> None:
        """Forget every track (e.g. the stream restarted)."""
        with self._lock:
            self.tracker.reset()
            self.states.clear()

    def update(self, result: PipelineResult, stamp_s: float,
               grids: dict[int, tuple[np.ndarray, bool]]) -> None:
        """Give `result`'s hands their track ids, smooth them and fuse their objects (in place);
        with object_async, the objects are each track's latest."""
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
                state.mesh = state.mesh_stamp_s = None
            new_hands[id(hand)] = self._smoothed(hand, track_id, state, stamp_s,
                                                 result.intrinsics)
            state.last_stamp_s = stamp_s
        if self._objects is None:
            result.objects = [self._object(item, new_hands[id(item.hand)],
                                           grids.get(id(item.hand))) for item in result.objects]
        else:
            hands = object_hands(result.hands, self.pipeline.config.hand)
            result.objects = [self._latest_object(new_hands[id(hand)]) for hand in hands]
        result.hands = [new_hands[id(hand)] for hand in result.hands]

    def _latest_object(self, hand: HandResult) -> HandObject:
        """object_async: the track's latest object, moved with the hand to this frame."""
        state = self.states[hand.track_id]
        if state.mesh_stamp_s is None:
            return HandObject(hand, None, OBJECT_PENDING)
        if state.mesh is None:
            return HandObject(hand, None, state.mesh_status)
        return HandObject(hand, _moved(state.mesh, state.mesh_c_T_w, hand.c_T_w),
                          state.mesh_status)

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
                grid: tuple[np.ndarray, bool] | None, mesh_every: int | None = None
                ) -> HandObject:
        """The object of `item` for the smoothed `hand`: fused when a grid was recorded, else
        the per-frame mesh moved with the hand. The fused grid is meshed every `mesh_every`
        frames (default: the fusion config's)."""
        if grid is None or not self.config.fusion.enabled:
            return HandObject(hand, _moved(item.mesh, item.hand.c_T_w, hand.c_T_w), item.status)
        state = self.states[hand.track_id]
        grid_values, mirrored = grid
        fused = state.fused.add(grid_values, hand.articulation, hand.score)
        new_grasp = state.mesh is None or state.mesh_grasp != state.fused.resets
        mesh_every = mesh_every or self.config.fusion.mesh_every
        due = (state.mesh_revision != state.fused.revision
               and state.frames_since_mesh + 1 >= mesh_every)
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
