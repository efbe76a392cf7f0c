"""Loss curves of a training run as a PNG."""
from __future__ import annotations

from pathlib import Path


def write_loss_curves(history: dict[str, list], path: Path) -> None:
    """history: {'train': [{'step', 'l1', 'eikonal', ...}], 'val': [{'step', 'l1'}]}."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    train, val = history.get('train', []), history.get('val', [])
    if train:
        steps = [r['step'] for r in train]
        axes[0].plot(steps, [r['l1'] * 120.0 for r in train], label='train L1 (clamped)')
        axes[1].plot(steps, [r['eikonal'] for r in train], label='train eikonal')
    if val:
        axes[0].plot([r['step'] for r in val], [r['l1'] * 120.0 for r in val], 'o-',
                     label='val L1 (true pose)')
    axes[0].set_ylabel('mean |SDF error|, mm')
    axes[1].set_ylabel('(|grad| - 1)^2')
    for ax in axes:
        ax.set_xlabel('iteration')
        ax.set_yscale('log')
        ax.grid(True, alpha=0.3)
        ax.legend()
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
