"""Make one GraspSample: object -> grasp -> render -> SDF labels -> MediaPipe's view of it.

`SampleMaker` holds what a worker process reuses between samples (the hand geometry, the last
object and its queries, MediaPipe). Randomness comes only from the Generator passed in, so a
sample depends on its seed alone, never on which worker made it or what it made before (the
object cache only saves time).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ihoi_core.data.format import GraspSample
from ihoi_core.data.grasp import GraspConfig, GraspStats, ObjectGeometry, synthesize
from ihoi_core.data.hand_geometry import hand_geometry
from ihoi_core.data.objects import ObjectConfig, ObjectInstance, make_object
from ihoi_core.data.scene import RenderedView, SceneConfig, render_grasp
from ihoi_core.data.sdf_labels import SdfSampleConfig, sample_sdf


@dataclass(frozen=True)
class SampleConfig:
    """Everything that shapes one sample."""

    grasp: GraspConfig = field(default_factory=GraspConfig)
    scene: SceneConfig = field(default_factory=SceneConfig)
    sdf: SdfSampleConfig = field(default_factory=SdfSampleConfig)
    objects: ObjectConfig = field(default_factory=ObjectConfig)
    run_mediapipe: bool = True  # fill the mp_* fields by running the real pipeline on the image
    clutter_probability: float = 0.3  # add the previous object as a distractor behind the hand
    tries: int = 4  # grasp + render tries per sample before it is dropped
    mp_match_fraction: float = 0.25  # a detection counts if its mean keypoint error is below
    #                                  this share of the true keypoint box side


@dataclass(frozen=True)
class ObjectSpec:
    """Which object a sample uses: a procedural family instance or an imported mesh."""

    object_id: str
    family: str  # procedural family or 'user'
    seed: int  # procedural parameters come from default_rng([seed]); unused for user meshes
    user_index: int = -1  # index into the imported meshes for family 'user'


@dataclass
class SampleInfo:
    """Per-sample facts for the shard's sidecar and the manifest statistics."""

    object_id: str
    family: str
    grasp_type: str
    viewpoint: str
    penetration_mm: float
    contacts: list
    hand_box_px: float
    mp_detected: bool  # MediaPipe found this hand (keypoints match the true ones)
    mp_right: bool  # ... and called it a right hand (only then are the mp_* fields filled)
    mp_error_px: float  # mean keypoint error of the matched detection (nan if none)


class SampleMaker:
    """Builds samples; one per worker process."""

    def __init__(self, config: SampleConfig, user_objects: list[ObjectInstance] | None = None):
        self.config = config
        self.geom = hand_geometry()
        self.user_objects = user_objects or []
        self._cache: dict[str, tuple[ObjectInstance, ObjectGeometry]] = {}
        self._previous: ObjectInstance | None = None
        self._pipeline = None

    def object(self, spec: ObjectSpec) -> tuple[ObjectInstance, ObjectGeometry]:
        """The object and its queries, cached (consecutive samples share objects)."""
        if spec.object_id not in self._cache:
            if len(self._cache) >= 2:
                self._cache.pop(next(iter(self._cache)))
            rng = np.random.default_rng([spec.seed])
            if spec.family == 'user':
                obj = self.user_objects[spec.user_index]
            else:
                obj = make_object(spec.family, rng, spec.object_id, self.config.objects)
            self._cache[spec.object_id] = (obj, ObjectGeometry(obj, np.random.default_rng(
                [spec.seed, 1])))
        return self._cache[spec.object_id]

    def pipeline(self):
        if self._pipeline is None:
            from ihoi_core.pipeline import Pipeline, PipelineConfig
            self._pipeline = Pipeline(PipelineConfig())
        return self._pipeline

    def make(self, spec: ObjectSpec, rng: np.random.Generator, stats: GraspStats,
             clutter: ObjectInstance | None = None
             ) -> tuple[GraspSample, SampleInfo] | None:
        """One sample for the object, or None when no grasp or view worked out."""
        obj, geo = self.object(spec)
        cfg = self.config
        for _ in range(cfg.tries):
            grasp = synthesize(self.geom, geo, rng, cfg.grasp, stats)
            if grasp is None:
                continue
            use_clutter = clutter is not None and clutter.object_id != obj.object_id and \
                rng.uniform() < cfg.clutter_probability
            view = render_grasp(rng, self.geom, grasp, obj, cfg.scene,
                                clutter=clutter if use_clutter else None,
                                occluded=geo.occluder(grasp.w_T_o))
            if view is None:
                stats.rejected['no viewpoint'] += 1
                continue
            labels = sample_sdf(rng, geo.sdf, grasp.w_T_o, cfg.sdf)
            sample = GraspSample(
                image=view.image, hand_mask=view.hand_mask, object_mask=view.object_mask,
                depth=view.depth, K=view.intrinsics.K.astype(np.float32),
                c_T_w=view.c_T_w.astype(np.float32),
                articulation=grasp.articulation.astype(np.float32),
                hand_scale=np.float32(grasp.scale), keypoints_2d=view.keypoints_2d,
                mp_detected=np.bool_(False), mp_articulation=np.zeros((15, 3), np.float32),
                mp_c_T_w=np.eye(4, dtype=np.float32), mp_hand_scale=np.float32(0.0),
                n_points=labels.n_points, sdf=labels.sdf, w_surface=labels.w_surface,
                object_id=np.array(obj.object_id), family=np.array(obj.family),
                grasp_type=np.array(grasp.grasp_type))
            info = SampleInfo(obj.object_id, obj.family, grasp.grasp_type, view.viewpoint,
                              grasp.penetration_m * 1000, grasp.contacts,
                              float((view.keypoints_2d.max(0) - view.keypoints_2d.min(0)).max()),
                              False, False, float('nan'))
            if cfg.run_mediapipe:
                self._run_mediapipe(view, sample, info)
            return sample, info
        return None

    def _run_mediapipe(self, view: RenderedView, sample: GraspSample, info: SampleInfo) -> None:
        result = self.pipeline()(view.image, view.intrinsics)
        best, best_err = None, np.inf
        for hand in result.hands:
            err = float(np.linalg.norm(hand.keypoints_2d - view.keypoints_2d, axis=1).mean())
            if err < best_err:
                best, best_err = hand, err
        if best is None or best_err > self.config.mp_match_fraction * info.hand_box_px:
            return
        info.mp_detected, info.mp_error_px = True, best_err
        if best.handedness != 'right':
            return  # a left-hand fit is mirrored: not comparable with the right-hand truth
        info.mp_right = True
        sample.mp_detected = np.bool_(True)
        sample.mp_articulation = best.articulation.astype(np.float32)
        sample.mp_c_T_w = best.c_T_w.astype(np.float32)
        sample.mp_hand_scale = np.float32(best.scale)
