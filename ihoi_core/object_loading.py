"""Choosing and loading the object stage from a checkpoint setting."""
from __future__ import annotations

from pathlib import Path

from ihoi_core.types import ObjectModel

SHIPPED_WEIGHTS = Path(__file__).parent / 'weights' / 'ihoi_sdf.pt'


def resolve_checkpoint(checkpoint: str) -> Path | None:
    """'' -> the shipped weights (None if the package has none), 'none' -> None, else the path.

    Raises FileNotFoundError for a named file that does not exist.
    """
    if checkpoint.lower() == 'none':
        return None
    if checkpoint == '':
        return SHIPPED_WEIGHTS if SHIPPED_WEIGHTS.is_file() else None
    path = Path(checkpoint).expanduser()
    if not path.is_file():
        raise FileNotFoundError(f'object model checkpoint not found: {path}')
    return path


def load_object_model(checkpoint: str) -> ObjectModel | None:
    """The object stage for a checkpoint setting, or None for hands only.

    Raises FileNotFoundError (missing file) or ValueError (corrupt or incompatible file).
    """
    path = resolve_checkpoint(checkpoint)
    if path is None:
        return None
    from ihoi_core.sdf.object_model import SDFObjectModel
    return SDFObjectModel.from_checkpoint(path)
