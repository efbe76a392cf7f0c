"""The training loop: seeded, resumable (checkpoints/latest.pt plus one per checkpoint step),
with a progress bar, a wall-clock budget and loss curves. Knows nothing about hands beyond
`make_batch`.

Learning rate: Adam at 5e-4 with a 200-iteration warm-up and a cosine decay to 5%, instead of a
flat 1e-4: the budget is short (~15k iterations from scratch) and DeepSDF trains its decoder at
5e-4. Not tuned on the real data; `--lr` sets it.
"""
from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np
import torch

from ihoi_core.progress import progress_bar
from ihoi_core.sdf.checkpoint import (FORMAT, WeightsError, load_model, read_checkpoint,
                                      save_atomic)
from ihoi_core.sdf.config import ModelConfig, TrainConfig
from ihoi_core.sdf.network import HandObjectSDF
from ihoi_core.training.curves import write_loss_curves
from ihoi_core.training.dataset import CompactSample, load_compact, make_batch
from ihoi_core.training.losses import Batch, sdf_losses, with_teacher_labels

WARMUP = 200


def learning_rate(step: int, cfg: TrainConfig) -> float:
    """Linear warm-up then cosine decay from cfg.learning_rate to 5% of it at cfg.iterations."""
    if step < WARMUP:
        return cfg.learning_rate * (step + 1) / WARMUP
    t = min(1.0, (step - WARMUP) / max(cfg.iterations - WARMUP, 1))
    return cfg.learning_rate * (0.05 + 0.95 * 0.5 * (1.0 + math.cos(math.pi * t)))


def start_from(model: HandObjectSDF, weights: Path) -> None:
    """Copy a weights file into a new run's model. Inputs that the model has and the file's
    lacks (the depth inputs, which come last) start at zero, so the run starts as that model."""
    state = read_checkpoint(weights)
    source_cfg = ModelConfig.from_dict(state['model_config'])
    if replace(source_cfg, depth_inputs=model.cfg.depth_inputs,
               depth_clamp=model.cfg.depth_clamp) != model.cfg:
        raise WeightsError(f'{weights} has another architecture than this run '
                           f'({source_cfg} against {model.cfg})')
    own = model.state_dict()
    missing = sorted(set(own) - set(state['state_dict']))
    if missing:
        raise WeightsError(f'{weights} lacks {", ".join(missing[:4])}')
    with torch.no_grad():
        for name, value in state['state_dict'].items():
            target = own[name]
            if value.shape != target.shape:
                if value.shape[:1] + value.shape[2:] != target.shape[:1] + target.shape[2:] or \
                        value.shape[1] > target.shape[1]:
                    raise WeightsError(f'{weights}: {name} is {tuple(value.shape)}, the run '
                                       f'needs {tuple(target.shape)}')
                target.zero_()
                target = target[:, :value.shape[1]]
            target.copy_(value)


def _load_splits(data_dir: Path, cfg: TrainConfig, rng: np.random.Generator,
                 with_depth: bool = False) -> tuple[list[CompactSample], list[CompactSample]]:
    """Train and validation samples (manifest splits 'train' and 'val'); without a manifest every
    shard trains, and without validation samples the validation set is the first val_samples
    training samples (then it measures fit, not generalization)."""
    manifest = data_dir / 'manifest.json'
    splits = json.loads(manifest.read_text()).get('splits', {}) if manifest.exists() else {}
    train = load_compact(data_dir, 'train' if 'train' in splits else None,
                         cfg.points_kept_per_sample, rng, with_depth)
    if not train:
        raise ValueError(f'no training samples in {data_dir}')
    val = (load_compact(data_dir, 'val', cfg.points_kept_per_sample, rng, with_depth)
           if 'val' in splits else [])
    return train, (val or train)[:cfg.val_samples]


def _val_batches(val: list[CompactSample], model_cfg: ModelConfig,
                 cfg: TrainConfig) -> list[Batch]:
    rng = np.random.default_rng(cfg.seed + 1)  # the same points for every evaluation
    ids = np.arange(len(val))
    enc = model_cfg.encoder
    return [make_batch(val, ids[i:i + cfg.batch_size], rng, enc.crop_size, enc.crop_scale, 2048,
                       None, model_cfg.depth_inputs) for i in range(0, len(ids), cfg.batch_size)]


@torch.no_grad()
def validation_l1(model: HandObjectSDF, batches: list[Batch], clamp: float) -> float:
    model.eval()
    errs = [sdf_losses(model, b, clamp, 0.0)['l1'].item() for b in batches]
    model.train()
    return float(np.mean(errs))


def train(data_dir: Path, out_dir: Path, model_cfg: ModelConfig = ModelConfig(),
          cfg: TrainConfig = TrainConfig(), resume: bool = True, log=print) -> Path:
    """Train (or resume) into out_dir; returns the path of checkpoints/latest.pt."""
    torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    ckpt_dir = out_dir / 'checkpoints'
    latest = ckpt_dir / 'latest.pt'
    model = HandObjectSDF(model_cfg)
    optimizer = torch.optim.Adam(model.parameters(), lr=cfg.learning_rate)
    step, history = 0, {'train': [], 'val': []}
    if resume and latest.exists():
        state = read_checkpoint(latest)
        # Compared as configs: a file from before a field existed holds that field's default.
        if ModelConfig.from_dict(state['model_config']) != model_cfg:
            raise WeightsError(f'{latest} was trained with another model config; use a new '
                               f'output folder or the same config')
        model.load_state_dict(state['state_dict'])
        optimizer.load_state_dict(state['optimizer'])
        step, history = state['step'], state['history']
        rng.bit_generator.state = state['numpy_rng']
        torch.set_rng_state(state['torch_rng'])
        log(f'resumed from {latest} at step {step}')
    elif cfg.init_weights:
        start_from(model, Path(cfg.init_weights))
        log(f'starting from {cfg.init_weights}')
    teacher = None
    if cfg.teacher:
        teacher, _ = load_model(Path(cfg.teacher))
        teacher.requires_grad_(False)
        if teacher.cfg.depth_inputs != model_cfg.depth_inputs:
            raise WeightsError(f'the teacher {cfg.teacher} and this run differ in depth inputs')
        log(f'labels from the teacher {cfg.teacher}')
    data_rng = np.random.default_rng(cfg.seed + 2)  # loading does not depend on the resume
    t_load = time.perf_counter()
    train_set, val_set = _load_splits(data_dir, cfg, data_rng, model_cfg.depth_inputs)
    val_batches = _val_batches(val_set, model_cfg, cfg)
    log(f'{len(train_set)} training and {len(val_set)} validation samples '
        f'({time.perf_counter() - t_load:.1f} s to load)')

    def save() -> None:
        state = {'format': FORMAT, 'model_config': model_cfg.to_dict(),
                 'train_config': asdict(cfg), 'state_dict': model.state_dict(),
                 'optimizer': optimizer.state_dict(), 'step': step, 'history': history,
                 'numpy_rng': rng.bit_generator.state, 'torch_rng': torch.get_rng_state()}
        save_atomic(state, latest)
        save_atomic(state, ckpt_dir / f'step_{step:07d}.pt')
        for old in sorted(ckpt_dir.glob('step_*.pt'))[:-cfg.keep_checkpoints]:
            old.unlink()
        write_loss_curves(history, out_dir / 'loss_curves.png')
        (out_dir / 'history.json').write_text(json.dumps(history))

    model.train()
    bar = progress_bar(cfg.iterations, initial=step)
    start, out_of_time = time.perf_counter(), False
    window: list[dict[str, float]] = []
    crop, crop_scale = model_cfg.encoder.crop_size, model_cfg.encoder.crop_scale
    while step < cfg.iterations:
        for group in optimizer.param_groups:
            group['lr'] = learning_rate(step, cfg)
        ids = rng.integers(len(train_set), size=cfg.batch_size)
        batch = make_batch(train_set, ids, rng, crop, crop_scale, cfg.points_per_sample,
                           cfg.augment, model_cfg.depth_inputs)
        if teacher is not None:
            batch = with_teacher_labels(teacher, batch)
        losses = sdf_losses(model, batch, cfg.clamp, cfg.eikonal_weight, cfg.eikonal_fraction)
        optimizer.zero_grad(set_to_none=True)
        losses['total'].backward()
        optimizer.step()
        step += 1
        window.append({k: v.item() for k, v in losses.items()})
        if step % cfg.log_every == 0 or step == cfg.iterations:
            record = {k: float(np.mean([w[k] for w in window])) for k in window[0]}
            history['train'].append({'step': step, **record})
            window = []
        if step % cfg.val_every == 0 or step == cfg.iterations:
            history['val'].append({'step': step,
                                   'l1': validation_l1(model, val_batches, cfg.clamp)})
        last_l1 = history['train'][-1]['l1'] * 120.0 if history['train'] else float('nan')
        bar.set_postfix_str(f'L1 {last_l1:.2f} mm', refresh=False)
        bar.update()
        out_of_time = cfg.minutes > 0 and time.perf_counter() - start > cfg.minutes * 60.0
        if step % cfg.checkpoint_every == 0 or step == cfg.iterations or out_of_time:
            save()
        if out_of_time:
            break
    bar.close()
    if out_of_time:
        log(f'stopping at step {step}: the {cfg.minutes} minute budget is spent')
    if not latest.exists():  # resumed at the end already
        save()
    return latest
