"""Choosing and loading the object stage from a checkpoint setting."""
from __future__ import annotations

from pathlib import Path

from ihoi_core.sdf import SHIPPED_RGBD_WEIGHTS, SHIPPED_WEIGHTS
from ihoi_core.types import ObjectModel


def resolve_checkpoint(checkpoint: str) -> Path | None:
    """'' -> the shipped weights (None if the package has none), 'rgbd' -> the shipped RGB-D
    weights, 'none' -> None, else the path.

    Raises FileNotFoundError for a named file that does not exist.
    """
    if checkpoint.lower() == 'none':
        return None
    if checkpoint.lower() == 'rgbd':
        if not SHIPPED_RGBD_WEIGHTS.is_file():
            raise FileNotFoundError(f'the RGB-D object model is not installed: '
                                    f'{SHIPPED_RGBD_WEIGHTS}')
        return SHIPPED_RGBD_WEIGHTS
    if checkpoint == '':
        return SHIPPED_WEIGHTS if SHIPPED_WEIGHTS.is_file() else None
    path = Path(checkpoint).expanduser()
    if not path.is_file():
        raise FileNotFoundError(f'object model checkpoint not found: {path}')
    return path


MESH_RESOLUTIONS = (16, 32, 64, 128)  # cells per side of the finest marching-cubes grid


def load_object_model(checkpoint: str, mesh_resolution: int = 64) -> ObjectModel | None:
    """The object stage for a checkpoint setting, warmed up, or None for hands only.

    mesh_resolution: cells per side of the finest grid over the normalized box (coarse-to-fine
    from 8 cells). Raises FileNotFoundError (missing file) or ValueError (corrupt or
    incompatible file, or an unsupported resolution).
    """
    if mesh_resolution not in MESH_RESOLUTIONS:
        raise ValueError(f'mesh_resolution must be one of {MESH_RESOLUTIONS}, got {mesh_resolution}')
    path = resolve_checkpoint(checkpoint)
    if path is None:
        return None
    from ihoi_core.sdf.config import InferenceConfig
    from ihoi_core.sdf.object_model import SDFObjectModel
    levels = {16: 1, 32: 2, 64: 3, 128: 4}[mesh_resolution]  # 9 points per axis, halved per level
    model = SDFObjectModel(path, InferenceConfig(coarse_resolution=9, levels=levels))
    model.warm_up()
    return model
