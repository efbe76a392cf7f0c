"""SDFObjectModel: the object stage of the pipeline (the ObjectModel protocol, types.py).

Per image: crop around the fitted hand, encode once, evaluate the SDF coarse-to-fine over the
hand's normalized box, marching cubes, then map the mesh to the camera frame with the hand's c_T_w.

Left hands are reconstructed in their mirrored right-hand view (hand_view.py).
"""
from __future__ import annotations

import functools
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from ihoi_core.frames import NORM_CENTER_W, NORM_HALF_SIZE_M
from ihoi_core.sdf import SHIPPED_WEIGHTS
from ihoi_core.sdf.checkpoint import load_model
from ihoi_core.sdf.config import InferenceConfig
from ihoi_core.sdf.crop import project
from ihoi_core.sdf.depth_crop import crop_depth, near_the_hand
from ihoi_core.sdf.depth_fusion import background_readings, fuse_depth_into_grid
from ihoi_core.sdf.folded_query import FoldedQuery
from ihoi_core.sdf.hand_view import (MIRROR_WRIST, Pose, hand_crop, model_keypoints_c,
                                     right_hand_pose, right_hand_view)
from ihoi_core.sdf.meshing import keep_components_near, mesh_from_grid, sparse_grid, update_grid
from ihoi_core.sdf.network import HandCondition, HandObjectSDF, ImageFeatures
from ihoi_core.types import CameraIntrinsics, HandResult, ObjectMesh

# A hand whose keypoints come nearer the camera plane than this (or lie behind it) has no
# usable crop: its projection is huge or undefined. Such fits happen with broken estimates.
MIN_HAND_DEPTH_M = 0.05


class HandTooCloseError(ValueError):
    """The hand is too near the camera (or behind it) to crop: see MIN_HAND_DEPTH_M."""


@dataclass
class EncodedHand:
    """One image encoded for one hand: what `query` needs (in the right-hand view)."""

    features: ImageFeatures
    condition: HandCondition  # right-hand view: c_T_w is the mirrored one for a left hand
    mirrored: bool  # True for a left hand


def hand_condition(pose: Pose) -> HandCondition:
    """The network's conditioning tensors (batch of one) for a right-hand-view pose."""
    return HandCondition(torch.tensor(pose.articulation[None], dtype=torch.float32),
                         torch.tensor([pose.scale], dtype=torch.float32),
                         torch.tensor(pose.c_T_w[None], dtype=torch.float32))


class SDFObjectModel:
    """Reconstructs the held object with a trained HandObjectSDF."""

    def __init__(self, weights: Path | str = SHIPPED_WEIGHTS,
                 config: InferenceConfig = InferenceConfig(),
                 model: HandObjectSDF | None = None):
        """Loads `weights` (WeightsError if missing or corrupt) unless a model is given."""
        self.model = model.eval() if model is not None else load_model(Path(weights))[0]
        self.config = config
        self._compiled_query = None  # torch.compile of model.query, made on first use

    def warm_up(self, iterations: int = 4) -> None:
        """Run the network a few times on a blank crop: the first calls of a new process are
        10-20x slower (kernel selection and allocation), which a live node should not see."""
        s = self.model.cfg.encoder.crop_size
        K = torch.tensor([[[1.5 * s, 0.0, s / 2], [0.0, 1.5 * s, s / 2], [0.0, 0.0, 1.0]]])
        c_T_w = torch.eye(4)[None].clone()
        c_T_w[0, 2, 3] = 0.5
        hand = HandCondition(torch.zeros(1, 15, 3), torch.ones(1), c_T_w)
        points = np.zeros((self.config.chunk_size, 3), np.float32)
        with torch.no_grad():
            features = self.model.encode(torch.zeros(1, 3, s, s), K)
        for _ in range(iterations):
            self.sdf_function(EncodedHand(features, hand, False))(points)

    def encode(self, image_rgb: np.ndarray, intrinsics: CameraIntrinsics,
               hand: HandResult, depth_m: np.ndarray | None = None) -> EncodedHand:
        """Crop around the hand and run the image encoder once (HandTooCloseError for a hand
        at or behind the camera). depth_m: the aligned depth (H, W) metres, 0 = no reading,
        read only by a depth model (ModelConfig.depth_inputs)."""
        image, K, pose, mirrored = right_hand_view(image_rgb, intrinsics.K, hand)
        c_keypoints = model_keypoints_c([pose])[0]
        depth = float(c_keypoints[:, 2].min())
        if not depth >= MIN_HAND_DEPTH_M:  # also catches NaN
            raise HandTooCloseError(f'hand keypoints at {depth:.3f} m depth, nearer than '
                                    f'{MIN_HAND_DEPTH_M} m to the camera: no object')
        enc = self.model.cfg.encoder
        crop, crop_K = hand_crop(image, K, pose, enc.crop_size, enc.crop_scale,
                                 uv=project(K, c_keypoints))
        image_t = torch.from_numpy(crop).permute(2, 0, 1)[None].float() / 255.0
        condition = hand_condition(pose)
        depth_t = None
        if self.model.cfg.depth_inputs and depth_m is not None:
            view_m = depth_m[:, ::-1] if mirrored else depth_m  # as right_hand_view's image
            depth_crop = near_the_hand(crop_depth(view_m, K, crop_K, enc.crop_size),
                                       pose.c_T_w[2, 3], self.config.network_depth_behind_wrist_m)
            depth_t = torch.from_numpy(depth_crop)[None, None]
        with torch.no_grad():
            features = self.model.encode(image_t, torch.tensor(crop_K[None], dtype=torch.float32),
                                         depth_t, condition)
        return EncodedHand(features, condition, mirrored)

    def sdf_function(self, encoded: EncodedHand):
        """A numpy callable (N, 3) normalized points -> (N,) SDF, normalized units.

        With config.compile_query the network runs compiled (torch.compile), on chunks padded to
        config.chunk_size so that one compiled graph serves every call."""
        compiled = self.config.compile_query
        chunk = self.config.chunk_size
        condition = encoded.condition
        condition.w_T_j  # the cached joint frames, computed once outside the compiled graph
        if self.config.folded_query and not compiled:
            with torch.inference_mode():
                query = FoldedQuery(self.model).fold(encoded.features, condition)
        else:
            query = functools.partial(self._query() if compiled else self.model.query,
                                      features=encoded.features, hand=condition)

        def sdf_fn(n_points: np.ndarray) -> np.ndarray:
            # Compiled graphs are guarded on the grad mode and torch.compile fails under
            # inference_mode: no_grad for them.
            with torch.no_grad() if compiled else torch.inference_mode():
                pts = torch.from_numpy(np.ascontiguousarray(n_points, np.float32))[None]
                count = pts.shape[1]
                if compiled and count < chunk:
                    pts = torch.nn.functional.pad(pts, (0, 0, 0, chunk - count))
                return query(pts)[0, :count].numpy()
        return sdf_fn

    def _query(self):
        """model.query compiled, or the eager one where torch.compile cannot work here (no C++
        compiler, an unsupported platform): then once a warning."""
        if self._compiled_query is None:
            self._compiled_query = compile_query(self.model)
        return self._compiled_query

    def reconstruct(self, image_rgb: np.ndarray, intrinsics: CameraIntrinsics,
                    hand: HandResult, depth_m: np.ndarray | None = None
                    ) -> tuple[ObjectMesh | None, str]:
        """The object mesh in the camera frame (metres), or None and the reason. depth_m:
        an aligned depth image (H, W) metres, 0 = no reading, fused into the field."""
        mesh, status, _ = self.reconstruct_with_field(image_rgb, intrinsics, hand,
                                                      depth_m=depth_m)
        return mesh, status

    def reconstruct_with_field(self, image_rgb: np.ndarray, intrinsics: CameraIntrinsics,
                               hand: HandResult, previous: 'FixedField | None' = None,
                               depth_m: np.ndarray | None = None):
        """Like reconstruct, plus the predicted field as a FixedField: a torch callable (N, 3)
        camera-frame metres -> (N,) metres, differentiable in the points (trilinear on the
        meshing grid), for test-time refinement. None when there is no mesh.

        previous: the FixedField of an earlier call on the same image with the same hand before
        test-time refinement: its image features are reused with the new hand, and the field is
        re-evaluated only at its surface (meshing.update_grid)."""
        cfg = self.config
        if previous is not None:
            pose, mirrored = right_hand_pose(hand)
            if mirrored != previous.encoded.mirrored:
                raise ValueError('previous field is of the other hand')
            encoded = EncodedHand(previous.encoded.features, hand_condition(pose), mirrored)
            # None when the surface left the updated points: then start afresh.
            grid, _ = update_grid(self.sdf_function(encoded), previous.grid, cfg.chunk_size)
            if grid is None:
                grid = self._sparse_grid(encoded)
            grid = self._with_depth(grid, encoded, hand, intrinsics, depth_m, image_rgb,
                                    self._background(depth_m, intrinsics, hand))
        else:
            grid, encoded, status = self.predict_grid(image_rgb, intrinsics, hand, depth_m)
            if grid is None:
                return None, status, None
        mesh, status = grid_mesh(grid, hand, encoded.mirrored, cfg.max_gap_to_hand_m)
        if mesh is None:
            return None, status, None
        return mesh, 'ok', FixedField(grid, np.asarray(hand.c_T_w, np.float64), encoded)

    def predict_grid(self, image_rgb: np.ndarray, intrinsics: CameraIntrinsics,
                     hand: HandResult, depth_m: np.ndarray | None = None
                     ) -> tuple[np.ndarray | None, EncodedHand | None, str]:
        """The predicted SDF on the meshing grid over the hand's normalized box (right-hand
        view; normalized units), without meshing it: (grid, encoding, 'ok'), or None, None and
        the reason. The video layer fuses these grids and meshes the fused one."""
        background = self._background(depth_m, intrinsics, hand)
        network_depth = depth_m if background is None else np.where(background, 0.0, depth_m)
        try:
            encoded = self.encode(image_rgb, intrinsics, hand, network_depth)
        except HandTooCloseError as error:
            return None, None, str(error)
        grid = self._with_depth(self._sparse_grid(encoded), encoded, hand, intrinsics, depth_m,
                                image_rgb, background)
        return grid, encoded, 'ok'

    @staticmethod
    def _background(depth_m: np.ndarray | None, intrinsics: CameraIntrinsics,
                    hand: HandResult) -> np.ndarray | None:
        """The readings of a wall or table top behind the hand (depth_fusion.py), or None:
        the network does not read them and the fusion does not take them for the object."""
        if depth_m is None or len(hand.c_mesh_vertices) == 0:
            return None
        return background_readings(depth_m, intrinsics, np.asarray(hand.c_T_w, np.float64),
                                   hand.handedness == 'left', hand.c_mesh_vertices)

    def _sparse_grid(self, encoded: EncodedHand) -> np.ndarray:
        cfg = self.config
        sdf_fn = self.sdf_function(encoded)
        grid, _ = sparse_grid(sdf_fn, cfg.chunk_size, cfg.coarse_resolution, cfg.levels,
                              cfg.band_factor, cfg.max_points)
        if not (grid < 0).any() and cfg.fallback_band_factor != cfg.band_factor:
            grid, _ = sparse_grid(sdf_fn, cfg.chunk_size, cfg.coarse_resolution, cfg.levels,
                                  cfg.fallback_band_factor, cfg.max_points)
        return grid

    @staticmethod
    def _with_depth(grid: np.ndarray, encoded: EncodedHand, hand: HandResult,
                    intrinsics: CameraIntrinsics, depth_m: np.ndarray | None,
                    image_rgb: np.ndarray, background: np.ndarray | None) -> np.ndarray:
        """The observed surface onto the grid (depth_fusion.py), when there is depth."""
        if depth_m is None:
            return grid
        return fuse_depth_into_grid(grid, np.asarray(hand.c_T_w, np.float64), encoded.mirrored,
                                    depth_m, intrinsics, hand.c_mesh_vertices, image_rgb,
                                    background=background)


def grid_mesh(grid: np.ndarray, hand: HandResult, mirrored: bool,
              max_gap_to_hand_m: float | None) -> tuple[ObjectMesh | None, str]:
    """The camera-frame mesh of an SDF grid over `hand`'s normalized box (right-hand view when
    mirrored), or None and the reason."""
    mesh, status = mesh_from_grid(grid)
    if mesh is None:
        return None, status
    n_verts, faces = mesh
    w_verts = n_verts.astype(np.float64) * NORM_HALF_SIZE_M + NORM_CENTER_W
    if mirrored:
        w_verts = w_verts @ MIRROR_WRIST
        faces = faces[:, ::-1]
    c_T_w = np.asarray(hand.c_T_w, np.float64)
    c_verts = w_verts @ c_T_w[:3, :3].T + c_T_w[:3, 3]
    if not np.isfinite(c_verts).all():
        return None, 'non-finite mesh vertices (bad hand transform?)'
    if max_gap_to_hand_m is not None:
        c_verts, faces = keep_components_near(c_verts, faces, hand.c_mesh_vertices,
                                              max_gap_to_hand_m)
    return ObjectMesh(c_verts.astype(np.float32), np.ascontiguousarray(faces, np.int32)), 'ok'


def compile_query(model: HandObjectSDF):
    """model.query through torch.compile (static shapes), falling back to the eager query with
    a warning when the first compiled call fails."""
    compiled = torch.compile(model.query, dynamic=False)
    state = {'query': None}

    def query(n_points, features, hand):
        if state['query'] is not None:
            return state['query'](n_points, features, hand)
        try:
            out = compiled(n_points, features, hand)
        except Exception as error:  # noqa: BLE001 (inductor raises many kinds; eager still works)
            warnings.warn(f'torch.compile of the object network failed, running it eagerly: '
                          f'{type(error).__name__}: {str(error)[:200]}', RuntimeWarning)
            state['query'] = model.query
            return model.query(n_points, features, hand)
        state['query'] = compiled
        return out
    return query


class FixedField:
    """The predicted SDF frozen on its meshing grid (normalized frame, indexed [x, y, z]),
    evaluated at camera-frame points: SDF (metres) = field(c_points (N, 3) metres). Keeps the
    image encoding it came from, for the recompute after refinement."""

    def __init__(self, grid: np.ndarray, c_T_w: np.ndarray, encoded: EncodedHand):
        self.grid = grid
        self.encoded = encoded
        self._sdf = _camera_sdf(grid, c_T_w, encoded.mirrored)

    def __call__(self, c_points: torch.Tensor) -> torch.Tensor:
        return self._sdf(c_points)


def _camera_sdf(grid: np.ndarray, c_T_w: np.ndarray, mirrored: bool):
    """Fixed SDF (metres) at camera-frame points from a normalized-frame grid indexed [x, y, z]."""
    volume = torch.from_numpy(np.ascontiguousarray(grid, np.float32))[None, None]  # (1,1,X,Y,Z)
    w_T_c = np.linalg.inv(c_T_w)
    if mirrored:  # the grid lives in the right-hand view: w_right = Z w_left
        w_T_c = np.diag([1.0, 1.0, -1.0, 1.0]) @ w_T_c
    w_R_c = torch.tensor(w_T_c[:3, :3], dtype=torch.float32)
    w_t_c = torch.tensor(w_T_c[:3, 3], dtype=torch.float32)
    centre = torch.tensor(NORM_CENTER_W, dtype=torch.float32)

    def sdf_fn(c_points: torch.Tensor) -> torch.Tensor:
        n_points = ((c_points.float() @ w_R_c.T + w_t_c) - centre) / NORM_HALF_SIZE_M
        coords = n_points.flip(-1).reshape(1, 1, 1, -1, 3)  # grid_sample wants (z, y, x) order
        values = torch.nn.functional.grid_sample(volume, coords, mode='bilinear',
                                                 padding_mode='border', align_corners=True)
        return values.reshape(-1) * NORM_HALF_SIZE_M

    return sdf_fn
