"""Typed results passed between the pipeline stages, the CLI and the ROS node.

Frames: `c_` camera optical frame (x right, y down, z forward, metres), `w_` a hand's wrist frame
(see hand_model.py). `c_T_w` maps wrist-frame points to the camera frame.
"""
from __future__ import annotations

import sys
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np


class InputError(ValueError):
    """Bad input (image, intrinsics, message): the frame is skipped with this message.

    `kind` names the problem independently of the input's values (e.g. 'image encoding'), so
    warnings can be rate-limited per kind; without one it is the place that raised the error
    (file and line), which no input can vary either.
    """

    def __init__(self, message: str, kind: str = ''):
        super().__init__(message)
        if not kind:
            caller = sys._getframe(1)
            kind = f'{caller.f_code.co_filename}:{caller.f_lineno}'
        self.kind = kind

    @staticmethod
    def quote(value, limit: int = 80) -> str:
        """`value` for a message: repr'd (no raw newlines or control characters) and cut to
        `limit` characters with an ellipsis, since it comes from the input."""
        full = str(value)
        text = repr(full[:limit])
        return text if len(full) <= limit and len(text) <= limit else text[:limit - 1] + '…'


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics in pixels for an image of `width` x `height`."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    # Default when no CameraInfo or flag is given: focal length = the image's longer side in pixels
    # (about 53 degrees horizontal field of view on a 4:3 image, typical of webcams), centred.
    @classmethod
    def default_for(cls, width: int, height: int) -> 'CameraIntrinsics':
        focal = float(max(width, height))
        return cls(focal, focal, width / 2.0, height / 2.0, int(width), int(height))

    @classmethod
    def from_values(cls, width: int, height: int, fx: float | None = None,
                    fy: float | None = None, cx: float | None = None,
                    cy: float | None = None) -> 'CameraIntrinsics':
        """The intrinsics from whatever is known (CameraInfo, CLI flags, node parameters).

        None or 0 means not known. One known focal length serves both axes (square pixels);
        neither gives default_for's; an unknown principal point coordinate is the image centre.
        Raises InputError for a non-finite value, a negative focal length or a non-positive
        image size.
        """
        default = cls.default_for(width, height)
        fx, fy, cx, cy = (0.0 if v is None else float(v) for v in (fx, fy, cx, cy))
        fx, fy = (fx or fy or default.fx), (fy or fx or default.fy)
        intrinsics = cls(fx, fy, cx or default.cx, cy or default.cy, int(width), int(height))
        intrinsics.validate()
        return intrinsics

    @property
    def K(self) -> np.ndarray:  # noqa: N802 (the usual name)
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def project(self, c_points: np.ndarray) -> np.ndarray:
        """(N, 3) camera-frame points -> (N, 2) pixels (depth clamped at 1 micrometre)."""
        z = np.maximum(c_points[:, 2], 1e-6)
        return np.stack([self.fx * c_points[:, 0] / z + self.cx,
                         self.fy * c_points[:, 1] / z + self.cy], 1)

    def back_project(self, u: np.ndarray, v: np.ndarray, z: np.ndarray) -> np.ndarray:
        """Pixels (u, v) at depths z (N,) metres -> (N, 3) camera-frame points."""
        return np.stack([(u - self.cx) * z / self.fx, (v - self.cy) * z / self.fy, z], 1)

    def validate(self) -> None:
        values = (self.fx, self.fy, self.cx, self.cy)
        if not all(np.isfinite(v) for v in values):
            raise InputError(f'non-finite camera intrinsics {values}')
        if self.fx <= 0 or self.fy <= 0:
            raise InputError(f'camera focal lengths must be positive, got fx={self.fx}, fy={self.fy}')
        if self.width <= 0 or self.height <= 0:
            raise InputError(f'camera image size must be positive, got {self.width}x{self.height}')

    def scaled_to(self, width: int, height: int) -> 'CameraIntrinsics':
        """The same camera for an image resized to width x height."""
        sx, sy = width / self.width, height / self.height
        return CameraIntrinsics(self.fx * sx, self.fy * sy, self.cx * sx, self.cy * sy, width, height)


@dataclass
class HandResult:
    """One fitted hand."""

    handedness: str  # 'right' or 'left', as seen by a normal (non-mirrored) camera
    score: float  # MediaPipe's handedness confidence, 0..1
    articulation: np.ndarray  # (15, 3) axis-angle per joint, MANO order, radians (right-hand model)
    scale: float  # hand size factor of the hand model (1.0 = 18.6 cm wrist to middle fingertip)
    c_T_w: np.ndarray  # (4, 4) camera-from-wrist transform
    keypoints_2d: np.ndarray  # (21, 2) detected image keypoints, pixels, MediaPipe order
    c_keypoints: np.ndarray  # (21, 3) fitted hand model keypoints, camera frame, metres
    reprojection_error_px: float  # mean distance between projected fitted and detected keypoints
    c_mesh_vertices: np.ndarray  # (V, 3) posed hand surface, camera frame, metres
    mesh_faces: np.ndarray  # (F, 3) int32 triangle indices, outward normals
    track_id: int | None = None  # the same hand's id over a stream's frames (video.py), or None
    depth_used: bool = False  # the aligned depth image placed this hand (depth_fit.py)

    @property
    def box_size_px(self) -> float:
        """Longer side of the detected keypoints' bounding box, pixels."""
        return float((self.keypoints_2d.max(0) - self.keypoints_2d.min(0)).max())


@dataclass
class ObjectMesh:
    """A reconstructed object surface."""

    c_vertices: np.ndarray  # (V, 3) float32, camera frame, metres
    faces: np.ndarray  # (F, 3) int32


@dataclass
class HandObject:
    """The object reconstructed for one hand."""

    hand: HandResult  # the hand it was reconstructed for (one of PipelineResult.hands)
    mesh: ObjectMesh | None
    status: str  # why mesh is None, or 'ok'


@dataclass
class PipelineResult:
    """Everything one image produced.

    `objects` holds one entry per hand that gets an object (the `hand` policy), the chosen hand
    first, then the others largest first; it is empty when no hand was chosen.
    """

    intrinsics: CameraIntrinsics
    hands: list[HandResult] = field(default_factory=list)  # every detected and fitted hand
    objects: list[HandObject] = field(default_factory=list)  # chosen hand first
    timings_ms: dict[str, float] = field(default_factory=dict)  # per stage, wall clock
    problems: list[str] = field(default_factory=list)  # what failed for one hand (to log)
    # 'none' (no depth given), 'ok', or the InputError kind of a depth image that was refused
    # (the frame then ran RGB-only; the message is in problems)
    depth_status: str = 'none'

    @property
    def hand(self) -> HandResult | None:
        """The hand chosen by the `hand` policy, or None."""
        return self.objects[0].hand if self.objects else None

    @property
    def object_mesh(self) -> ObjectMesh | None:
        """The chosen hand's object, or None."""
        return self.objects[0].mesh if self.objects else None

    @property
    def object_status(self) -> str:
        """'ok', or why the chosen hand has no object ('no hand' when none was chosen)."""
        return self.objects[0].status if self.objects else 'no hand'

    @property
    def other_objects(self) -> list[HandObject]:
        """The hands after the chosen one, with their objects."""
        return self.objects[1:]


class ObjectModel(Protocol):
    """The object stage: reconstructs the held object from the image and the fitted hand."""

    def reconstruct(self, image_rgb: np.ndarray, intrinsics: CameraIntrinsics,
                    hand: HandResult) -> tuple[ObjectMesh | None, str]:
        """Returns the mesh in the camera frame (or None) and a status ('ok' or why not)."""
        ...

    def reconstruct_with_field(self, image_rgb: np.ndarray, intrinsics: CameraIntrinsics,
                               hand: HandResult, previous: Any = None
                               ) -> tuple[ObjectMesh | None, str, Any]:
        """reconstruct, plus the object's field for refinement: a differentiable callable from
        (N, 3) camera-frame torch points to (N,) signed distances, metres (None without a mesh).

        `previous`: the field of an earlier call on this image; its encoding is reused.
        """
        ...
