"""`ihoi bench`: per-stage latency of the pipeline over repeated runs on one image."""
from __future__ import annotations

import os
import platform
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ihoi_core.image_io import read_image_rgb

SAMPLE_IMAGE = Path(__file__).parent / 'assets' / 'sample_hand.png'


@dataclass
class BenchReport:
    image: str
    repeats: int
    hand_found: int  # runs in which a hand was fitted
    object_found: int  # runs that produced an object mesh
    stages_ms: dict[str, list[float]]

    def summary(self) -> dict[str, dict[str, float]]:
        return {stage: {'median': float(np.median(v)), 'p90': float(np.percentile(v, 90)),
                        'mean': float(np.mean(v))} for stage, v in self.stages_ms.items()}

    def table(self) -> str:
        lines = [f'image: {self.image}  runs: {self.repeats}  hand found: {self.hand_found}  '
                 f'object found: {self.object_found}  cpus: {os.cpu_count()}',
                 f'{"stage":<10}{"median ms":>12}{"p90 ms":>12}{"mean ms":>12}']
        for stage, s in self.summary().items():
            lines.append(f'{stage:<10}{s["median"]:>12.1f}{s["p90"]:>12.1f}{s["mean"]:>12.1f}')
        return '\n'.join(lines)

    def to_dict(self) -> dict:
        return {'image': self.image, 'repeats': self.repeats, 'hand_found': self.hand_found,
                'object_found': self.object_found, 'cpu_count': os.cpu_count(),
                'machine': platform.machine(), 'stages_ms': self.summary()}


def run_bench(pipeline, image_path: str = '', repeats: int = 30, warmup: int = 3) -> BenchReport:
    """Time `repeats` runs of the pipeline on one image after `warmup` untimed runs."""
    path = Path(image_path) if image_path else SAMPLE_IMAGE
    image = read_image_rgb(str(path))
    for _ in range(warmup):
        pipeline(image)
    stages: dict[str, list[float]] = {}
    hands = objects = 0
    for _ in range(repeats):
        result = pipeline(image)
        hands += result.hand is not None
        objects += result.object_mesh is not None
        for stage, ms in result.timings_ms.items():
            stages.setdefault(stage, []).append(ms)
    return BenchReport(str(path), repeats, hands, objects, stages)
