"""Reading images from files."""
from __future__ import annotations

import cv2
import numpy as np

from ihoi_core.types import InputError


def read_image_rgb(path: str) -> np.ndarray:
    """Read an image file as (H, W, 3) uint8 RGB; raises InputError if it cannot be decoded."""
    data = np.fromfile(path, np.uint8)  # OSError if missing
    image = cv2.imdecode(data, cv2.IMREAD_COLOR) if data.size else None
    if image is None:
        raise InputError(f'cannot decode image file {path}')
    return image[..., ::-1].copy()
