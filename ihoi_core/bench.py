"""`ihoi bench`: per-stage latency of the pipeline over repeated runs on one image."""
from __future__ import annotations

import os
import platform
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ihoi_core.image_io import read_image_rgb

SAMPLE_IMAGE = Path(__file__).parent / 'assets' / 'sample_hand.png'
DEPTH_IMAGE = Path(__file__).parent / 'assets' / 'demo_hand.png'  # a render with its depth:
DEPTH_SAMPLE = DEPTH_IMAGE.with_name('demo_hand_depth.png')  # 16-bit mm, intrinsics in .json


@dataclass
class BenchReport:
    image: str
    repeats: int
    hand_found: int  # runs in which a hand was fitted
    object_found: int  # runs that produced an object mesh
    stages_ms: dict[str, list[float]]
    depth_used: int = 0  # runs in which the depth placed a hand (ihoi bench --depth)

    def add(self, result) -> None:
        """Count one timed PipelineResult."""
        self.repeats += 1
        self.hand_found += result.hand is not None
        self.object_found += result.object_mesh is not None
        self.depth_used += any(hand.depth_used for hand in result.hands)
        for stage, ms in result.timings_ms.items():
            self.stages_ms.setdefault(stage, []).append(ms)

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
                'object_found': self.object_found, 'depth_used': self.depth_used,
                'cpu_count': os.cpu_count(),
                'machine': platform.machine(), 'stages_ms': self.summary()}


def run_bench(pipeline, image_path: str = '', repeats: int = 30, warmup: int = 3) -> BenchReport:
    """Time `repeats` runs of the pipeline on one image after `warmup` untimed runs."""
    path = Path(image_path) if image_path else SAMPLE_IMAGE
    image = read_image_rgb(str(path))
    for _ in range(warmup):
        pipeline(image)
    report = BenchReport(str(path), 0, 0, 0, {})
    for _ in range(repeats):
        report.add(pipeline(image))
    return report


def depth_sample_intrinsics():
    """The CameraIntrinsics that rendered DEPTH_IMAGE and DEPTH_SAMPLE."""
    import json

    from ihoi_core.types import CameraIntrinsics
    values = json.loads(DEPTH_IMAGE.with_suffix('.json').read_text())['intrinsics']
    return CameraIntrinsics(**values)


def run_depth_bench(pipeline, image_rgb: np.ndarray, image_name: str, depth, intrinsics,
                    repeats: int = 30, warmup: int = 3) -> dict[str, BenchReport]:
    """Time the pipeline on one image without and with its aligned depth (a DepthImage),
    alternating which goes first in each repeat; {'rgb': report, 'rgbd': report}."""
    modes = {'rgb': {}, 'rgbd': {'depth': depth}}
    reports = {mode: BenchReport(image_name, 0, 0, 0, {}) for mode in modes}
    for repeat in range(warmup + repeats):
        order = list(modes) if repeat % 2 == 0 else list(modes)[::-1]
        for mode in order:
            result = pipeline(image_rgb, intrinsics, **modes[mode])
            if repeat >= warmup:
                reports[mode].add(result)
    return reports


def depth_bench_table(reports: dict[str, BenchReport]) -> str:
    """Both modes' medians per stage and the median of the per-repeat differences."""
    rgb, rgbd = reports['rgb'], reports['rgbd']
    lines = [f'image: {rgb.image}  runs: {rgb.repeats} pairs, alternating  hand found: '
             f'{rgb.hand_found} / {rgbd.hand_found}  placed by depth: '
             f'{rgbd.depth_used}  cpus: {os.cpu_count()}',
             f'{"stage":<10}{"RGB ms":>10}{"RGB-D ms":>10}{"RGB-D - RGB (median of pairs)":>32}']
    for stage in rgb.stages_ms:
        a, b = rgb.stages_ms[stage], rgbd.stages_ms.get(stage, [])
        if len(a) != len(b):
            continue
        diff = float(np.median(np.subtract(b, a)))
        lines.append(f'{stage:<10}{np.median(a):>10.1f}{np.median(b):>10.1f}{diff:>+32.1f}')
    return '\n'.join(lines)


# Interleaved A/B runs: on a shared machine the load drifts, so each repeat runs every variant
# once (in a rotating order) and the figures to compare are ratios of medians from one run.

VARIANT_KEYS = ('threads', 'busy', 'coarse_resolution', 'levels', 'band_factor', 'max_points',
                'chunk_size', 'compile_query', 'folded_query')


@dataclass(frozen=True)
class Variant:
    """One setting of the object stage to time: torch threads and InferenceConfig fields."""

    name: str  # as given on the command line, e.g. 'threads=1,max_points=12000'
    threads: int = 0  # torch intra-op threads for this variant; 0 = the process's setting
    inference: dict | None = None  # InferenceConfig fields to change; None = the pipeline's own
    busy: int | None = None  # busy-loop processes running during this variant; None = all


def parse_variant(text: str) -> Variant:
    """'threads=1,max_points=12000' -> Variant (ValueError for an unknown key or bad value)."""
    changes = {}
    for item in filter(None, text.split(',')):
        key, _, value = item.partition('=')
        if key not in VARIANT_KEYS or not value:
            raise ValueError(f'variant item {item!r}: expected KEY=VALUE, KEY one of '
                             f'{", ".join(VARIANT_KEYS)}')
        changes[key] = (float(value) if key == 'band_factor' else
                        bool(int(value)) if key in ('compile_query', 'folded_query')
                        else int(value))
    threads, busy = changes.pop('threads', 0), changes.pop('busy', None)
    return Variant(text or 'default', threads, changes, busy)


def busy_loop() -> None:
    """Hold one core busy until terminated (the contention of the bench's --busy)."""
    while True:
        pass


def start_busy_processes(count: int) -> list:
    """`count` processes that each spin one core; stop them with stop_busy_processes."""
    import multiprocessing
    processes = [multiprocessing.get_context('spawn').Process(target=busy_loop, daemon=True)
                 for _ in range(count)]
    for process in processes:
        process.start()
    return processes


def set_busy(processes: list, running: int | None) -> None:
    """Let the first `running` busy processes spin and pause the others (None: all spin)."""
    import signal
    for i, process in enumerate(processes):
        os.kill(process.pid, signal.SIGCONT if running is None or i < running else
                signal.SIGSTOP)


def stop_busy_processes(processes: list) -> None:
    set_busy(processes, None)  # a paused process would hold its SIGTERM until continued
    for process in processes:
        process.terminate()
        process.join()


def run_interleaved(pipeline, variants: list[Variant], image_path: str = '', repeats: int = 20,
                    warmup: int = 2, busy_processes: list = ()) -> dict[str, BenchReport]:
    """Time the pipeline under each variant, alternating the variants within every repeat.

    The variants change the torch threads and the object model's InferenceConfig in place (both
    are restored afterwards), and how many of `busy_processes` spin (the others are paused).
    Returns one BenchReport per variant name.
    """
    import torch
    from dataclasses import replace
    path = Path(image_path) if image_path else SAMPLE_IMAGE
    image = read_image_rgb(str(path))
    model = pipeline.object_model
    base_config, base_threads = getattr(model, 'config', None), torch.get_num_threads()
    reports = {v.name: BenchReport(str(path), 0, 0, 0, {}) for v in variants}
    try:
        for repeat in range(warmup + repeats):
            shift = repeat % len(variants)
            for variant in variants[shift:] + variants[:shift]:
                torch.set_num_threads(variant.threads or base_threads)
                if busy_processes:
                    set_busy(list(busy_processes), variant.busy)
                if base_config is not None:
                    model.config = replace(base_config, **(variant.inference or {}))
                result = pipeline(image)
                if repeat >= warmup:
                    reports[variant.name].add(result)
    finally:
        torch.set_num_threads(base_threads)
        if base_config is not None:
            model.config = base_config
    return reports


def interleaved_table(reports: dict[str, BenchReport], busy: int) -> str:
    """Median and p90 per stage and variant, and each median's ratio to the first variant's."""
    names = list(reports)
    first = reports[names[0]].summary()
    lines = [f'interleaved, {reports[names[0]].repeats} runs per variant, cpus: '
             f'{os.cpu_count()}, busy-loop processes: {busy}',
             f'{"variant":<40}{"stage":<10}{"median ms":>10}{"p90 ms":>10}{"ratio":>8}']
    for name in names:
        for stage, s in reports[name].summary().items():
            ratio = s['median'] / first[stage]['median'] if first.get(stage, {}).get('median') \
                else float('nan')
            lines.append(f'{name:<40}{stage:<10}{s["median"]:>10.1f}{s["p90"]:>10.1f}'
                         f'{ratio:>8.2f}')
    return '\n'.join(lines)


STREAM_MODES = ('sequential', 'overlapped', 'video', 'async')


def _stream_block(pipeline, image, seconds: float, rate_hz: float, mode: str
                  ) -> tuple[list[float], list[float]]:
    """A camera at rate_hz for `seconds` into the node's FrameQueue (latest frame wins, a stale
    one traded for the next), run in `mode` (STREAM_MODES):
    end-to-end latencies (ms, arrival to the frame's object) and, in 'async', the age of each
    frame's object shape (ms)."""
    import threading
    import time

    from ihoi_core.overlap import FrameQueue, Overlapped
    from ihoi_core.video import VideoConfig, VideoPipeline
    inbox, stop, latencies, ages = FrameQueue(), threading.Event(), [], []  # as the node's

    def feed():
        next_s = time.perf_counter()
        while not stop.is_set():
            inbox.put(None)
            next_s += 1.0 / rate_hz
            time.sleep(max(0.0, next_s - time.perf_counter()))

    def second(item):
        stage, arrived_s = item
        pipeline.objects(stage)
        latencies.append((time.perf_counter() - arrived_s) * 1e3)

    def first(arrived_s):
        return pipeline.hands(image), arrived_s

    video, object_model = None, pipeline.object_model
    if mode in ('video', 'async'):  # the fusion records grids in place of the object model
        video = VideoPipeline(pipeline, VideoConfig(object_async=mode == 'async'))

    def through_video(arrived_s):
        result = video(image, None, arrived_s)
        latencies.append((time.perf_counter() - arrived_s) * 1e3)
        if 'object_age' in result.timings_ms:
            ages.append(result.timings_ms['object_age'])

    overlapped = Overlapped(first, second) if mode == 'overlapped' else None
    run = {'sequential': lambda t: second(first(t)), 'overlapped': overlapped,
           'video': through_video, 'async': through_video}[mode]
    feeder = threading.Thread(target=feed, daemon=True)
    feeder.start()
    end_s = time.perf_counter() + seconds
    while time.perf_counter() < end_s:
        _, arrived_s = inbox.take()
        run(arrived_s)
    stop.set()
    for closable in (overlapped, video):
        if closable is not None:
            closable.close()
    pipeline.object_model = object_model
    feeder.join()
    return latencies, ages


def run_stream(pipeline, image_path: str = '', seconds: float = 5.0, blocks: int = 4,
               rate_hz: float = 30.0, modes: tuple[str, ...] = STREAM_MODES
               ) -> dict[str, dict[str, float]]:
    """The modes (STREAM_MODES) on a rate_hz stream of one image, in alternating blocks of
    `seconds`: {mode: {'hz', 'median_ms', 'p90_ms', 'frames', 'object_age_ms'}}."""
    image = read_image_rgb(str(Path(image_path) if image_path else SAMPLE_IMAGE))
    for mode in modes:
        _stream_block(pipeline, image, 1.0, rate_hz, mode)  # warm-up, threads included
    latencies, ages = {mode: [] for mode in modes}, {mode: [] for mode in modes}
    for block in range(blocks):
        for mode in (modes if block % 2 == 0 else modes[::-1]):
            lat, age = _stream_block(pipeline, image, seconds, rate_hz, mode)
            latencies[mode] += lat
            ages[mode] += age
    return {mode: {'hz': len(latencies[mode]) / (seconds * blocks),
                   'median_ms': float(np.median(latencies[mode])),
                   'p90_ms': float(np.percentile(latencies[mode], 90)),
                   'frames': len(latencies[mode]),
                   'object_age_ms': float(np.median(ages[mode])) if ages[mode] else float('nan')}
            for mode in modes}


# The object stage in parts, and the floor of its point queries: `python -m ihoi_core.bench`.

OBJECT_PARTS = ('encode', 'queries', 'grid', 'mesh', 'object', 'products')


def object_stage_parts(pipeline, image_path: str = '', repeats: int = 15, warmup: int = 2
                       ) -> tuple[dict[str, list[float]], int]:
    """Wall ms per part of the object stage on the bench image's chosen hand, per repeat:
    'encode' (crop + image encoder), 'queries' (the point network), 'grid' (the rest of the
    coarse-to-fine grid), 'mesh' (marching cubes, components, camera frame), 'object' (their
    sum), and 'products': the decoder's matrix products and activations alone (folded
    weights, inputs given) on as many points in the same chunks, the floor of 'queries' with
    this network and point count. Also returns the points queried per frame."""
    import time

    import torch

    from ihoi_core.sdf.folded_query import FoldedQuery
    from ihoi_core.sdf.meshing import sparse_grid
    from ihoi_core.sdf.object_model import grid_mesh
    image = read_image_rgb(str(Path(image_path) if image_path else SAMPLE_IMAGE))
    result = pipeline(image)
    if result.hand is None:
        raise ValueError('no hand found in the bench image')
    model, hand, cfg = pipeline.object_model, result.hand, pipeline.object_model.config
    folded = FoldedQuery(model.model)
    parts: dict[str, list[float]] = {name: [] for name in OBJECT_PARTS}
    queried = 0
    for repeat in range(warmup + repeats):
        spent = {'queries': 0.0}
        start = time.perf_counter()
        encoded = model.encode(image, result.intrinsics, hand)
        encoded_s = time.perf_counter()
        sdf_fn = model.sdf_function(encoded)

        def timed(points, sdf_fn=sdf_fn, spent=spent):
            t = time.perf_counter()
            values = sdf_fn(points)
            spent['queries'] += time.perf_counter() - t
            return values
        grid, queried = sparse_grid(timed, cfg.chunk_size, cfg.coarse_resolution, cfg.levels,
                                    cfg.band_factor, cfg.max_points)
        grid_s = time.perf_counter()
        grid_mesh(grid, hand, encoded.mirrored, cfg.max_gap_to_hand_m)
        end = time.perf_counter()
        with torch.inference_mode():
            hands = folded.fold(encoded.features, encoded.condition)
            chunks = [torch.rand(1, hands.weight.shape[-1], min(cfg.chunk_size, queried - at))
                      for at in range(0, queried, cfg.chunk_size)]
            t = time.perf_counter()
            for inputs in chunks:
                hands.decoder_tail(inputs)
            products_s = time.perf_counter() - t
        if repeat < warmup:
            continue
        for name, seconds in (('encode', encoded_s - start), ('queries', spent['queries']),
                              ('grid', grid_s - encoded_s - spent['queries']),
                              ('mesh', end - grid_s), ('object', end - start),
                              ('products', products_s)):
            parts[name].append(seconds * 1e3)
    return parts, queried


def main(argv=None) -> int:
    """Print object_stage_parts for the pipeline the bench would build (one hand); with several
    --checkpoint, for each, their repeats interleaved."""
    import argparse

    from ihoi_core.settings import PipelineSettings, build_pipeline
    parser = argparse.ArgumentParser(description='The object stage in parts, and the floor of '
                                                 'its point queries (the decoder products).')
    parser.add_argument('--image', default='', help='default: the embedded 640x480 sample')
    parser.add_argument('--repeats', type=int, default=15)
    parser.add_argument('--torch-threads', type=int, default=PipelineSettings.torch_threads)
    parser.add_argument('--checkpoint', action='append',
                        help="object weights ('' = the shipped ones, the default); repeat it "
                        'to time several, repeat by repeat in turn')
    args = parser.parse_args(argv)
    pipelines = {name: build_pipeline(PipelineSettings(hand='largest', max_hands=1,
                                                       torch_threads=args.torch_threads,
                                                       checkpoint=name))
                 for name in dict.fromkeys(args.checkpoint or [''])}
    parts = {name: {part: [] for part in OBJECT_PARTS} for name in pipelines}
    queried = {}
    for repeat in range(args.repeats):
        for name, pipeline in pipelines.items():
            one, queried[name] = object_stage_parts(pipeline, args.image, 1,
                                                    warmup=2 if repeat == 0 else 0)
            for part, values in one.items():
                parts[name][part] += values
    for name, by_part in parts.items():
        print(f"object stage of {name or 'the shipped weights'}, {args.repeats} runs, "
              f'{queried[name]} points queried per frame, torch threads {args.torch_threads}, '
              f'cpus: {os.cpu_count()}')
        print(f'{"part":<10}{"median ms":>12}{"p90 ms":>12}')
        for part, values in by_part.items():
            print(f'{part:<10}{np.median(values):>12.1f}{np.percentile(values, 90):>12.1f}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
