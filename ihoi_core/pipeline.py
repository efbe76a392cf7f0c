"""The per-image pipeline: detect hands, fit the hand model, reconstruct the held object."""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ihoi_core.depth import DepthImage, align_depth, depth_from_raw
from ihoi_core.depth_fit import DepthFitConfig, place_with_depth
from ihoi_core.geometry import transform_points
from ihoi_core.hand_fit import (HandFit, HandFitConfig, fit_hand, posed_keypoints,
                                reprojection_error)
from ihoi_core.hand_mesh import hand_mesh, mirror_faces
from ihoi_core.hand_model import mirror_wrist_points
from ihoi_core.mediapipe_hands import DetectorConfig, HandDetection, MediaPipeHands
from ihoi_core.refine import RefineConfig, refine_hand, warm_up_refinement
from ihoi_core.settings import DEFAULT_MAX_IMAGE_PIXELS, HAND_CHOICES
from ihoi_core.types import (CameraIntrinsics, HandObject, HandResult, InputError, ObjectModel,
                             PipelineResult)


@dataclass(frozen=True)
class PipelineConfig:
    """What the pipeline does per image."""

    # Which hands get an object: 'all' (each its own; the largest is the chosen one), or only
    # the 'largest', the largest 'right' or the largest 'left'. Each extra hand costs one more
    # object stage (and refinement) per image.
    hand: str = 'all'
    max_image_pixels: int = DEFAULT_MAX_IMAGE_PIXELS  # larger images are rejected (InputError)
    # Below this MediaPipe handedness score, fit both sides and keep the lower reprojection error
    # (the mirrored fit of the wrong side reprojects clearly worse).
    handedness_check_below: float = 0.9
    detector: DetectorConfig = field(default_factory=DetectorConfig)
    fit: HandFitConfig = field(default_factory=HandFitConfig)
    refine: bool = False  # test-time refinement of the chosen hand against the object (refine.py)
    refinement: RefineConfig = field(default_factory=RefineConfig)
    depth_fit: DepthFitConfig = field(default_factory=DepthFitConfig)  # with a depth image

    def __post_init__(self):
        if self.hand not in HAND_CHOICES:
            raise ValueError(f'hand must be one of {HAND_CHOICES}, got {self.hand!r}')


def validate_image(image_rgb: np.ndarray, max_pixels: int) -> np.ndarray:
    """Check an RGB image; returns it C-contiguous. Raises InputError naming the problem."""
    if not isinstance(image_rgb, np.ndarray):
        raise InputError(f'image must be a numpy array, got {type(image_rgb).__name__}')
    if image_rgb.ndim != 3 or image_rgb.shape[2] != 3:
        raise InputError(f'image must be (H, W, 3) RGB, got shape {image_rgb.shape}')
    if image_rgb.dtype != np.uint8:
        raise InputError(f'image must be uint8, got {image_rgb.dtype}')
    h, w = image_rgb.shape[:2]
    if h == 0 or w == 0:
        raise InputError(f'image is empty ({w}x{h})')
    if h * w > max_pixels:
        raise InputError(f'image {w}x{h} exceeds the limit of {max_pixels} pixels')
    return np.ascontiguousarray(image_rgb)


def choose_hand(hands: list[HandResult], policy: str) -> HandResult | None:
    """The hand whose results are published first: the largest ('largest' and 'all'), or the
    largest of the requested side."""
    if policy in ('right', 'left'):
        hands = [h for h in hands if h.handedness == policy]
    return max(hands, key=lambda h: h.box_size_px, default=None)


def other_hands(hands: list[HandResult], chosen: HandResult) -> list[HandResult]:
    """Every hand but `chosen`, largest first: with the policy 'all' each gets its own object."""
    return sorted((h for h in hands if h is not chosen), key=lambda h: -h.box_size_px)


def object_hands(hands: list[HandResult], policy: str) -> list[HandResult]:
    """The hands that get an object under `policy`: the chosen one first, then with 'all' the
    others, largest first (PipelineResult.objects' order)."""
    chosen = choose_hand(hands, policy)
    if chosen is None:
        return []
    return [chosen, *(other_hands(hands, chosen) if policy == 'all' else [])]


@dataclass
class HandStage:
    """A frame after Pipeline.hands: its image and a result holding the fitted hands."""

    image_rgb: np.ndarray  # (H, W, 3) uint8, validated
    result: PipelineResult  # hands and their timings; objects still empty
    depth_m: np.ndarray | None = None  # (H, W) aligned depth, metres (NaN = none), or None


class Pipeline:
    """Image in, fitted hands and the held object's mesh out. One instance per thread."""

    def __init__(self, config: PipelineConfig = PipelineConfig(),
                 object_model: ObjectModel | None = None, detector: MediaPipeHands | None = None):
        self.config = config
        self.object_model = object_model
        self.detector = detector or MediaPipeHands(config.detector)
        self.mesh = hand_mesh()
        if config.refine and object_model is not None:
            warm_up_refinement(self.mesh)

    def __call__(self, image_rgb: np.ndarray, intrinsics: CameraIntrinsics | None = None,
                 depth: DepthImage | np.ndarray | None = None) -> PipelineResult:
        """depth: an aligned depth image (DepthImage, or a raw uint16 mm / float m array);
        a refused one (its kind in result.depth_status) leaves the frame RGB-only."""
        return self.objects(self.hands(image_rgb, intrinsics, depth))

    def hands(self, image_rgb: np.ndarray, intrinsics: CameraIntrinsics | None = None,
              depth: DepthImage | np.ndarray | None = None) -> HandStage:
        """The first half of a frame: detect and fit the hands (MediaPipe; this thread's)."""
        image_rgb = validate_image(image_rgb, self.config.max_image_pixels)
        h, w = image_rgb.shape[:2]
        intrinsics = self._intrinsics_for(intrinsics, w, h)
        depth_m, depth_status, depth_problem = _aligned_depth(depth, w, h)
        timings = {}
        start = time.perf_counter()
        detections = self.detector.detect(image_rgb)
        timings['detect'] = _ms_since(start)
        start = time.perf_counter()
        hands = [self._fit(det, intrinsics, depth_m) for det in detections]
        timings['fit'] = _ms_since(start)
        result = PipelineResult(intrinsics, hands, timings_ms=timings, depth_status=depth_status)
        if depth_problem:
            result.problems.append(depth_problem)
        return HandStage(image_rgb, result, depth_m)

    def objects(self, stage: HandStage) -> PipelineResult:
        """The second half: the objects of the hands of `stage` (torch), which it completes.
        May run on another thread than `hands`, one frame behind it (overlap.py)."""
        result, timings = stage.result, stage.result.timings_ms
        hands = object_hands(result.hands, self.config.hand)
        if hands:
            # the object models that take depth get it; RGB-only calls stay as they were
            depth_kw = {} if stage.depth_m is None else {'depth_m': stage.depth_m}
            result.objects = [self._object_or_failure(stage.image_rgb, result.intrinsics, hand,
                                                      result, timings, depth_kw)
                              for hand in hands]
        timings['total'] = sum(timings.values())
        return result

    @staticmethod
    def _intrinsics_for(intrinsics: CameraIntrinsics | None, w: int, h: int) -> CameraIntrinsics:
        if intrinsics is None:
            return CameraIntrinsics.default_for(w, h)
        intrinsics.validate()
        if (intrinsics.width, intrinsics.height) != (w, h):  # e.g. a resized image stream
            return intrinsics.scaled_to(w, h)
        return intrinsics

    def _object_or_failure(self, image_rgb: np.ndarray, intrinsics: CameraIntrinsics,
                           hand: HandResult, result: PipelineResult,
                           timings: dict[str, float], depth_kw: dict) -> HandObject:
        """_object_for, but a failure costs this hand's object only (noted in result.problems),
        not the frame's other results."""
        if self.object_model is None:  # hands only: each hand still gets its entry
            return HandObject(hand, None, 'no object model')
        try:
            return self._object_for(image_rgb, intrinsics, hand, result, timings, depth_kw)
        except Exception as error:  # noqa: BLE001 (the hands and other objects stay good)
            result.problems.append(f'{hand.handedness} hand: object stage failed: '
                                   f'{type(error).__name__}: {error}')
            return HandObject(hand, None, 'object stage failed')

    def _object_for(self, image_rgb: np.ndarray, intrinsics: CameraIntrinsics, hand: HandResult,
                    result: PipelineResult, timings: dict[str, float],
                    depth_kw: dict) -> HandObject:
        """Reconstruct `hand`'s object (and refine the hand against it when configured).

        A refined hand replaces `hand` in `result.hands`; stage times add up over the hands. A
        failing refinement keeps the unrefined hand and its object (noted in result.problems).
        """
        start = time.perf_counter()
        if not self.config.refine:
            mesh, status = self.object_model.reconstruct(image_rgb, intrinsics, hand, **depth_kw)
            _add_ms(timings, 'object', start)
            return HandObject(hand, mesh, status)
        mesh, status, sdf_fn = self.object_model.reconstruct_with_field(
            image_rgb, intrinsics, hand, **depth_kw)
        _add_ms(timings, 'object', start)
        if sdf_fn is None:
            return HandObject(hand, mesh, status)
        start = time.perf_counter()
        try:
            refined = self._refine(hand, sdf_fn, intrinsics)
            # As the paper: the SDF was fixed while refining; recompute it once (near the first
            # surface only, which is what a refined hand can move).
            new_mesh, new_status, _ = self.object_model.reconstruct_with_field(
                image_rgb, intrinsics, refined, previous=sdf_fn, **depth_kw)
        except Exception as error:  # noqa: BLE001 (the first object is still good)
            result.problems.append(f'{hand.handedness} hand: refinement failed, unrefined hand '
                                   f'kept: {type(error).__name__}: {error}')
            return HandObject(hand, mesh, status)
        result.hands[result.hands.index(hand)] = refined
        if new_mesh is not None:  # else keep the first mesh rather than lose it
            mesh, status = new_mesh, new_status
        _add_ms(timings, 'refine', start)
        return HandObject(refined, mesh, status)

    def _refine(self, hand: HandResult, sdf_fn, intrinsics: CameraIntrinsics) -> HandResult:
        left = hand.handedness == 'left'
        out = refine_hand(self.mesh, hand.articulation, hand.scale, hand.c_T_w, left,
                          hand.keypoints_2d, intrinsics, sdf_fn, self.config.refinement)
        c_keypoints = posed_keypoints(out.articulation, hand.scale, out.c_T_w, left)
        fit = HandFit(out.articulation, hand.scale, out.c_T_w, c_keypoints,
                      reprojection_error(intrinsics, c_keypoints, hand.keypoints_2d))
        return self.hand_result(hand.handedness, hand.score, hand.keypoints_2d, fit,
                                hand.depth_used)

    def _fit(self, det: HandDetection, intrinsics: CameraIntrinsics,
             depth_m: np.ndarray | None = None) -> HandResult:
        fit = fit_hand(det.keypoints_2d, det.world_keypoints, det.handedness, intrinsics,
                       self.config.fit)
        if det.score < self.config.handedness_check_below:
            other = 'left' if det.handedness == 'right' else 'right'
            other_fit = fit_hand(det.keypoints_2d, det.world_keypoints, other, intrinsics,
                                 self.config.fit)
            if other_fit.reprojection_error_px < fit.reprojection_error_px:
                det = HandDetection(det.keypoints_2d, det.world_keypoints, other, 1.0 - det.score)
                fit = other_fit
        depth_used = False
        if depth_m is not None:
            placement = place_with_depth(fit, depth_m, det.keypoints_2d, intrinsics,
                                         self.config.depth_fit)
            fit, depth_used = placement.fit, placement.used
        return self.hand_result(det.handedness, det.score, det.keypoints_2d, fit, depth_used)

    def hand_result(self, handedness: str, score: float, keypoints_2d: np.ndarray,
                    fit: HandFit, depth_used: bool = False) -> HandResult:
        """The HandResult of a fit: the posed mesh in the camera frame, mirrored for a left hand."""
        w_vertices = self.mesh.pose_np(fit.articulation, fit.scale)
        faces = self.mesh.faces
        if handedness == 'left':
            # c_T_w of a left hand maps its mirrored wrist frame; mirror the model's mesh into it.
            w_vertices = mirror_wrist_points(w_vertices)
            faces = mirror_faces(faces)
        c_vertices = transform_points(fit.c_T_w, w_vertices).astype(np.float32)
        return HandResult(handedness, score, fit.articulation, fit.scale, fit.c_T_w,
                          keypoints_2d, fit.c_keypoints, fit.reprojection_error_px,
                          c_vertices, faces, depth_used=depth_used)

    def close(self) -> None:
        self.detector.close()


def _aligned_depth(depth: DepthImage | np.ndarray | None, width: int, height: int
                   ) -> tuple[np.ndarray | None, str, str]:
    """(depth metres at the image size or None, depth_status, problem message or '')."""
    if depth is None:
        return None, 'none', ''
    try:
        image = depth if isinstance(depth, DepthImage) else depth_from_raw(depth)
        return align_depth(image, width, height).depth_m, 'ok', ''
    except InputError as error:
        return None, error.kind, f'depth refused, frame runs RGB-only: {error}'


def _ms_since(start: float) -> float:
    return (time.perf_counter() - start) * 1000.0


def _add_ms(timings: dict[str, float], stage: str, start: float) -> None:
    timings[stage] = timings.get(stage, 0.0) + _ms_since(start)
