"""What a user chooses about the pipeline, and the one way to build a Pipeline from it.

The `ihoi` commands, `ihoi bag` and the ROS node all fill a `PipelineSettings` (from flags or
parameters) and call `build_pipeline`. Light to import: the pipeline itself (MediaPipe, torch) is
imported only when one is built.
"""
from __future__ import annotations

from dataclasses import dataclass

HAND_CHOICES = ('all', 'largest', 'right', 'left')
DEFAULT_MAX_IMAGE_PIXELS = 4096 * 4096


@dataclass(frozen=True)
class PipelineSettings:
    """The user-facing choices; PipelineConfig holds these and the fixed internals."""

    hand: str = 'all'  # which hands get an object: all, largest, right or left
    checkpoint: str = ''  # object model weights: '' = the shipped ones (if any), 'rgbd' = the
    # shipped RGB-D ones, 'none' = hands
    mesh_resolution: int = 64  # finest marching-cubes grid of the object mesh, cells per side
    refine: bool = False  # test-time refinement of the hand against the object
    refine_iterations: int = 6  # its iteration budget (Adam steps); RefineConfig's default
    hand_length_m: float = 0.0  # the operator's hand, wrist to middle fingertip; 0 = estimate
    max_hands: int = 2  # hands MediaPipe looks for per frame
    tracking: bool = False  # MediaPipe's video mode: follow hands from frame to frame
    max_image_pixels: int = DEFAULT_MAX_IMAGE_PIXELS  # larger images are refused (InputError)
    # Time a second MediaPipe pass on tiles may add to a frame whose hands were missed or
    # small (hand_search.py); 0 = off. Off with tracking. Measured in docs/realtime.md.
    hand_search_budget_ms: float = 0.0
    # torch intra-op threads of the object stage; 0 = torch's default (one per core). One: two
    # threads collapse beside any busy process (docs/realtime.md).
    torch_threads: int = 1
    # Over a stream's frames (video.py): track ids, One Euro smoothing, the fused object.
    tracks: bool = True  # track ids (Marker ids, ~/hand_tracks); off = each frame on its own
    smoothing: bool = True  # smooth each track's joints, wrist pose and scale
    smoothing_min_cutoff_hz: float = 4.0  # One Euro cutoff at rest: lower = smoother, more lag
    smoothing_beta: float = 0.2  # One Euro cutoff rise with speed: higher = less lag in motion
    # Fuse each track's object over a steady grasp: as accurate as per frame, a third of the
    # flicker, cheaper per frame (docs/video.md).
    fuse_object: bool = True
    # The object stage on a thread of its own (video.py; needs tracks): each frame is answered
    # after its hands, with its track's latest object, at a lower camera-frame F@5
    # (docs/realtime.md). Offline tools always run every frame's object in order.
    object_async: bool = False

    def pipeline_config(self):
        """The PipelineConfig these settings give (ValueError for a bad hand or hand length)."""
        from ihoi_core.hand_fit import HandFitConfig
        from ihoi_core.mediapipe_hands import DetectorConfig
        from ihoi_core.pipeline import PipelineConfig
        from ihoi_core.refine import RefineConfig
        return PipelineConfig(
            hand=self.hand, max_image_pixels=self.max_image_pixels,
            detector=DetectorConfig.for_frames(self.max_hands, self.tracking,
                                               self.hand_search_budget_ms),
            fit=HandFitConfig(hand_length_m=self.hand_length_m or None), refine=self.refine,
            refinement=RefineConfig(iterations=self.refine_iterations))


    def video_config(self):
        """The VideoConfig these settings give (ValueError for bad smoothing values)."""
        from ihoi_core.fusion import FusionConfig
        from ihoi_core.smoothing import SmoothingConfig
        from ihoi_core.video import VideoConfig
        return VideoConfig(
            tracks=self.tracks, fusion=FusionConfig(enabled=self.fuse_object),
            object_async=self.object_async,
            smoothing=SmoothingConfig(enabled=self.smoothing,
                                      min_cutoff_hz=self.smoothing_min_cutoff_hz,
                                      beta=self.smoothing_beta))


def build_pipeline(settings: PipelineSettings):
    """ihoi_core's Pipeline for `settings`, its object model loaded and warmed up.

    Raises FileNotFoundError (a named checkpoint is missing) or ValueError (a corrupt or
    incompatible checkpoint, a bad setting); MediaPipe's own errors pass through.
    """
    from ihoi_core.object_loading import load_object_model
    from ihoi_core.pipeline import Pipeline
    config = settings.pipeline_config()
    if settings.torch_threads:
        import torch
        torch.set_num_threads(settings.torch_threads)  # process-wide: before the warm-up
    return Pipeline(config, load_object_model(settings.checkpoint, settings.mesh_resolution))
