"""Checkpoint and weights files of the SDF model.

A weights file is a torch.save'd dict {'format': 'ihoi-sdf-1', 'model_config': dict,
'state_dict': ..., 'step': int, 'train_config': dict}; a training checkpoint has the same keys plus
the optimizer, the loss history and the random generators' states, so either loads as weights.
Files are written to a temporary name and renamed, so a crash never leaves half a checkpoint.
"""
from __future__ import annotations

import io
import os
from pathlib import Path

import torch

from ihoi_core.sdf.config import ModelConfig
from ihoi_core.sdf.network import HandObjectSDF

FORMAT = 'ihoi-sdf-1'


class WeightsError(ValueError):
    """A weights file is missing, unreadable or not an SDF model of this project."""


def save_atomic(obj: dict, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    buf = io.BytesIO()
    torch.save(obj, buf)
    tmp = path.with_name(path.name + '.tmp')
    tmp.write_bytes(buf.getvalue())
    os.replace(tmp, path)


def read_checkpoint(path: Path) -> dict:
    """Load a weights or checkpoint file; raises WeightsError with the reason."""
    path = Path(path)
    if not path.is_file():
        raise WeightsError(f'SDF model weights not found: {path} (train them with `ihoi train`, '
                           f'or pass the path of a weights file)')
    try:
        data = torch.load(path, map_location='cpu', weights_only=True)
    except Exception as exc:  # torch raises several types for truncated or foreign files
        raise WeightsError(f'SDF model weights file {path} is corrupt or not a torch file: '
                           f'{type(exc).__name__}: {exc}') from exc
    if not isinstance(data, dict) or data.get('format') != FORMAT:
        raise WeightsError(f'{path} is not an ihoi SDF weights file (expected format {FORMAT!r})')
    return data


def load_model(path: Path) -> tuple[HandObjectSDF, dict]:
    """The model of a weights/checkpoint file, in eval mode, and the file's dict."""
    data = read_checkpoint(path)
    try:
        model = HandObjectSDF(ModelConfig.from_dict(data['model_config']))
        model.load_state_dict(data['state_dict'])
    except (KeyError, TypeError, ValueError, RuntimeError) as exc:
        reason = str(exc) if len(str(exc)) < 400 else str(exc)[:400] + '...'
        raise WeightsError(f'{path} does not match the SDF model (trained by another version of '
                           f'the code?): {reason}') from exc
    return model.eval(), data


def export_weights(checkpoint: Path, out: Path) -> None:
    """Strip a training checkpoint to a weights file (model, configs, step)."""
    data = read_checkpoint(checkpoint)
    keep = {k: data[k] for k in ('format', 'model_config', 'state_dict', 'step', 'train_config')
            if k in data}
    save_atomic(keep, Path(out))
