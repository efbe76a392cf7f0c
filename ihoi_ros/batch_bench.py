"""Throughput of `ihoi batch` with different worker counts, on generated bags.

Writes `--bags` demo sequences (make_demo_sequence.py, each with its own camera motion, zoom and
blurred frames), then runs the batch on all of them with each worker count in turn, alternating
the counts per repeat so that a contended machine slows each equally. Prints, per run, frames/s
over the whole command (Ray start and the model load included) and the workers' peak memory;
then the mean frames/s per worker count and the ratio to the first.

    python -m ihoi_ros.batch_bench --bags 20 --frames 6 --workers 1 2 --repeats 2
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import sys
import tempfile
from dataclasses import replace
from pathlib import Path


def write_bags(folder: Path, bags: int, frames: int, width: int, height: int) -> list[Path]:
    """`bags` demo sequences, varied per bag, as sqlite3 rosbag2 folders."""
    from ihoi_core.image_io import read_image_rgb
    from ihoi_ros.make_demo_sequence import (SAMPLE_IMAGE, SequenceConfig, demo_frames,
                                             sidecar_intrinsics, write_sequence)
    image = read_image_rgb(str(SAMPLE_IMAGE))
    intrinsics = sidecar_intrinsics(str(SAMPLE_IMAGE))
    paths = []
    for index in range(bags):
        config = SequenceConfig(frames=frames, width=width, height=height,
                                motion_px=0.03 + 0.01 * (index % 5),
                                zoom=0.04 + 0.02 * (index % 3), blurred_every=4 + index % 3)
        path = folder / f'bag_{index:03d}'
        write_sequence(path, demo_frames(image, config, intrinsics), config, 'sqlite3')
        paths.append(path)
    return paths


def main(argv: list[str] | None = None) -> int:
    from ihoi_core.settings import PipelineSettings
    from ihoi_ros.batch import BatchConfig, PipelineFactory, run_batch
    parser = argparse.ArgumentParser(prog='python -m ihoi_ros.batch_bench',
                                     description=__doc__.split('\n\n')[0])
    parser.add_argument('--bags', type=int, default=20)
    parser.add_argument('--frames', type=int, default=6, help='frames per bag')
    parser.add_argument('--size', default='640x480', help='WIDTHxHEIGHT of the frames')
    parser.add_argument('--workers', type=int, nargs='+', default=[1, 2])
    parser.add_argument('--repeats', type=int, default=2)
    parser.add_argument('--checkpoint', default='', help="'none' = hands only")
    parser.add_argument('--json', default='', help='also write the runs to this file')
    args = parser.parse_args(argv)
    width, height = (int(v) for v in args.size.lower().split('x'))
    root = Path(tempfile.mkdtemp(prefix='ihoi_batch_bench_'))
    runs = []
    try:
        write_bags(root / 'in', args.bags, args.frames, width, height)
        factory = PipelineFactory(PipelineSettings(checkpoint=args.checkpoint))
        base = BatchConfig(inputs=(str(root / 'in'),), output='')
        for repeat in range(args.repeats):
            order = args.workers if repeat % 2 == 0 else args.workers[::-1]
            for workers in order:
                output = root / f'out_{repeat}_{workers}'
                with open(os.devnull, 'w') as quiet:
                    result = run_batch(replace(base, output=str(output), workers=workers),
                                       factory, stream=quiet)
                frames = sum(record.get('frames', 0) for record in result.records)
                peak = max(record.get('worker_peak_rss_mib', 0.0) for record in result.records)
                # from the first bag's start to the last bag's end: Ray's start left out
                span_s = (max(r['ended_unix_s'] for r in result.records)
                          - min(r['started_unix_s'] for r in result.records))
                loads = [r['model_load_s'] for r in result.records if r['model_load_s']]
                run = {'workers': workers, 'repeat': repeat, 'frames': frames,
                       'with_object': sum(r.get('with_object', 0) for r in result.records),
                       'wall_s': round(result.wall_s, 2),
                       'frames_per_s': round(frames / result.wall_s, 3),
                       'tasks_s': round(span_s, 2),
                       'tasks_frames_per_s': round(frames / span_s, 3),
                       'model_loads': len(loads), 'model_load_s': max(loads, default=0.0),
                       # cores the workers kept busy between the first bag's start and the end
                       'cores_busy': round(sum(r['cpu_s'] for r in result.records) / span_s, 2),
                       'cpu_s_per_frame': round(sum(r['cpu_s'] for r in result.records)
                                                / max(frames, 1), 3),
                       'worker_peak_rss_mib': peak,
                       'failed': result.count('failed')}
                runs.append(run)
                print(json.dumps(run), flush=True)
                shutil.rmtree(output)
    finally:
        shutil.rmtree(root, ignore_errors=True)
    means = {}
    for key in ('frames_per_s', 'tasks_frames_per_s'):
        means[key] = {w: statistics.mean(r[key] for r in runs if r['workers'] == w)
                      for w in args.workers}
    first = args.workers[0]
    for workers in args.workers:
        whole, tasks = means['frames_per_s'][workers], means['tasks_frames_per_s'][workers]
        print(f'{workers} worker(s): {whole:.2f} frames/s over the command '
              f'(x{whole / means["frames_per_s"][first]:.2f}), {tasks:.2f} frames/s from the '
              f'first bag to the last (x{tasks / means["tasks_frames_per_s"][first]:.2f})')
    if args.json:
        Path(args.json).write_text(json.dumps({'args': vars(args), 'runs': runs,
                                               'means': means}, indent=1))
    return 0


if __name__ == '__main__':
    sys.exit(main())
