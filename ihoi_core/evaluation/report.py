"""The evaluation's human-readable outputs: the markdown table, the robustness plot and the
contact sheet of reconstructions (image view and a novel view)."""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from ihoi_core.overlay import HAND_COLOR, OBJECT_COLOR, render_mesh
from ihoi_core.types import CameraIntrinsics

_LABELS = {'f5': 'F@5mm ↑', 'f10': 'F@10mm ↑', 'chamfer_mm': 'CD mm ↓',
           'intersection_cm3': 'IV cm³ ↓', 'wrist_f5': 'wrist F@5mm ↑',
           'wrist_f10': 'wrist F@10mm ↑'}
_RATIOS = {'f5_ratio_ours_to': 'F5 of ours / other', 'wrist_f5_ratio_ours_to': 'wrist-frame F5'}


def _cell(entry: dict, metric: str) -> str:
    m = entry[metric]
    digits = 3 if 'f5' in metric or 'f10' in metric else 2
    return f"{m['mean']:.{digits}f} [{m['ci95'][0]:.{digits}f}, {m['ci95'][1]:.{digits}f}]"


def write_markdown(report: dict, path: Path) -> None:
    """One table per split and condition (rows: methods), then F5 per condition, then ratios."""
    lines = ['# Object reconstruction', '',
             'Means with bootstrap 95% intervals. CD: symmetric mean of unsquared nearest-'
             'neighbour distances (mm); IV: hand/object intersection volume; F = 0 when no mesh.',
             'All in the camera frame except the wrist columns: prediction in the conditioning '
             "hand's wrist frame against the truth in the true hand's (the paper's code's "
             'protocol; the wrist pose error cancels).', '']
    for split, data in report['splits'].items():
        noise = data['noise_model']
        lines += [f"## {split}: {data['num_samples']} samples, {data['num_objects']} objects, "
                  f"{data['num_families']} families", '', f"Pose noise 1x: {noise['source']}.", '']
        for condition, methods in data['results'].items():
            lines += [f'### {condition}', '',
                      '| method | ' + ' | '.join(_LABELS.values()) + ' | no mesh | ms |',
                      '|---|' + '---|' * (len(_LABELS) + 2)]
            for method, entry in methods.items():
                if method in _RATIOS:
                    continue
                cells = [_cell(entry, m) for m in _LABELS]
                lines.append(f'| {method} | ' + ' | '.join(cells) +
                             f" | {entry['no_mesh_rate']:.1%} | {entry['median_ms']:.0f} |")
            for key, title in _RATIOS.items():
                ratios = methods.get(key, {})
                if ratios:
                    lines += ['', f'{title} (paired bootstrap 95%): ' + ', '.join(
                        f"{m} {r['ratio']:.2f} [{r['ci95'][0]:.2f}, {r['ci95'][1]:.2f}]"
                        for m, r in ratios.items())]
            lines.append('')
    path.write_text('\n'.join(lines) + '\n')


def write_robustness_plot(report: dict, path: Path) -> None:
    """F5 versus the pose-noise level, one line per method (error bars: 95% intervals); one
    column per split, rows: camera frame, wrist frame."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    levels = {'true': 0.0, 'noise0.5': 0.5, 'noise1': 1.0, 'noise1.5': 1.5}
    splits = report['splits']
    frames = {'f5': 'camera frame', 'wrist_f5': 'wrist frame'}
    fig, axes = plt.subplots(len(frames), len(splits), figsize=(5 * len(splits), 7.2),
                             squeeze=False)
    for col, (split, data) in enumerate(splits.items()):
        results = data['results']
        for row, (metric, frame) in enumerate(frames.items()):
            ax = axes[row, col]
            for method in report['methods']:
                xs, ys, lo, hi = [], [], [], []
                for cond, level in levels.items():
                    if cond in results and metric in results[cond].get(method, {}):
                        m = results[cond][method][metric]
                        xs.append(level)
                        ys.append(m['mean'])
                        lo.append(m['mean'] - m['ci95'][0])
                        hi.append(m['ci95'][1] - m['mean'])
                if xs:
                    ax.errorbar(xs, ys, yerr=[lo, hi], marker='o', capsize=3, label=method)
            ax.set_xlabel('hand-pose noise (x MediaPipe-fit error)')
            ax.set_ylabel('F-score @ 5 mm')
            ax.set_title(f'{split}, {frame}')
            ax.grid(True, alpha=0.3)
            ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def novel_view(c_points: np.ndarray, centre: np.ndarray, angle: float) -> np.ndarray:
    """Rotate camera-frame points about the vertical axis through centre (a side view)."""
    c, s = np.cos(angle), np.sin(angle)
    rot = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
    return (c_points - centre) @ rot.T + centre


def draw_points(canvas: np.ndarray, intr: CameraIntrinsics, c_points: np.ndarray,
                 color: tuple[int, int, int]) -> None:
    z = np.maximum(c_points[:, 2], 1e-3)
    uv = np.stack([intr.fx * c_points[:, 0] / z + intr.cx,
                   intr.fy * c_points[:, 1] / z + intr.cy], 1)
    for u, v in np.round(uv[::5]).astype(int):
        if 0 <= u < canvas.shape[1] and 0 <= v < canvas.shape[0]:
            canvas[v, u] = color


def _tile(sample, mesh_by_method: dict, methods: list[str], size: int = 192) -> np.ndarray:
    """One row: the image with the prediction, then per method a novel view, then the truth."""
    intr = sample.intrinsics
    first = mesh_by_method[methods[0]]
    centre = sample.c_surface.mean(0)
    tiles = []
    image_view = np.ascontiguousarray(sample.image.copy())
    if first['c_vertices'] is not None:
        render_mesh(image_view, intr, first['c_vertices'], first['faces'], OBJECT_COLOR, 0.7)
    tiles.append(label(image_view, f'image + {methods[0]}'))
    for method in methods:
        canvas = np.full_like(sample.image, 255)
        m = mesh_by_method[method]
        hand = m['hand']
        render_mesh(canvas, intr, novel_view(hand.c_mesh_vertices, centre, np.pi / 2),
                    hand.mesh_faces, HAND_COLOR, 0.9)
        if m['c_vertices'] is not None:
            render_mesh(canvas, intr, novel_view(m['c_vertices'], centre, np.pi / 2),
                        m['faces'], OBJECT_COLOR, 0.9)
        tiles.append(label(canvas, f'{method}, side view'))
    truth = np.full_like(sample.image, 255)
    render_mesh(truth, intr, novel_view(first['hand'].c_mesh_vertices, centre, np.pi / 2),
                first['hand'].mesh_faces, HAND_COLOR, 0.9)
    draw_points(truth, intr, novel_view(sample.c_surface, centre, np.pi / 2), (20, 60, 200))
    tiles.append(label(truth, 'true surface, side view'))
    return np.hstack([cv2.resize(t, (size, size)) for t in tiles])


def label(image: np.ndarray, text: str) -> np.ndarray:
    out = np.ascontiguousarray(image.copy())
    cv2.putText(out, text, (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
    return out


def write_contact_sheet(samples: list, meshes: list[dict], path: Path,
                        condition: str = 'noise1') -> None:
    """Rows of the first samples' reconstructions under `condition` (or the first one run)."""
    if not meshes:
        return
    available = [m['condition'] for m in meshes]
    cond = condition if condition in available else available[0]
    rows = []
    for i in sorted({m['sample'] for m in meshes}):
        by_method = {m['method']: m for m in meshes if m['sample'] == i and m['condition'] == cond}
        if by_method:
            rows.append(_tile(samples[i], by_method, list(by_method)))
    if rows:
        sheet = np.vstack(rows)
        cv2.imwrite(str(path), cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR))
