"""Throughput of `ihoi batch` with different worker counts, on generated bags.

Writes `--bags` demo sequences (make_demo_sequence.py, each with its own camera motion, zoom and
blurred frames), then runs the batch on all of them with each worker count in turn, alternating
the counts per repeat so that a contended machine slows each equally. Prints, per run, frames/s
over the whole command (Ray start and the model load included), from the first bag's start to
the last bag's end, and the same less the longest model load (the workers load at once); the CPU
s per frame without the model loads, and the workers' peak memory; then the medians per worker
count and their ratio to the first.

`--sample-threads S` also prints per run where the CPU went from S seconds on: each Ray
process's cores and each busy worker's busiest threads (from /proc).

`--ceiling` measures instead what the machine gives at best: the same single-threaded work (a
torch MLP, numpy on a 1 MiB grid, the pipeline itself on the sample image) in 1 and 2
concurrent processes, no Ray, alternating per repeat.

    python -m ihoi_ros.batch_bench --bags 20 --frames 6 --workers 1 2 --repeats 2
    python -m ihoi_ros.batch_bench --bags 10 --frames 6 --workers 2 --repeats 1 --sample-threads 10
    python -m ihoi_ros.batch_bench --ceiling mlp numpy pipeline --workers 1 2 --repeats 4
"""
from __future__ import annotations

import argparse
import contextlib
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
    parser.add_argument('--sample-threads', type=float, default=0.0, metavar='S',
                        help='also print, per run, the CPU of every Ray process and of the '
                        "workers' threads, from S seconds after the start (0 = off)")
    parser.add_argument('--ceiling', nargs='+', default=[], choices=CEILING_WORKLOADS,
                        help='measure these workloads in --workers concurrent processes instead')
    parser.add_argument('--units', type=int, default=20,
                        help='--ceiling: units of work per process and run')
    args = parser.parse_args(argv)
    if args.ceiling:
        runs = ceiling(args.ceiling, args.workers, args.units, args.repeats)
        if args.json:
            Path(args.json).write_text(json.dumps({'args': vars(args), 'runs': runs}, indent=1))
        return 0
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
                sampler = ProcessSampler(args.sample_threads) if args.sample_threads else None
                with open(os.devnull, 'w') as quiet, sampler or contextlib.nullcontext():
                    result = run_batch(replace(base, output=str(output), workers=workers),
                                       factory, stream=quiet)
                frames = sum(record.get('frames', 0) for record in result.records)
                peak = max(record.get('worker_peak_rss_mib', 0.0) for record in result.records)
                # from the first bag's start to the last bag's end: Ray's start left out
                span_s = (max(r['ended_unix_s'] for r in result.records)
                          - min(r['started_unix_s'] for r in result.records))
                loads = [r['model_load_s'] for r in result.records if r['model_load_s']]
                load_cpu_s = sum(r['model_load_cpu_s'] for r in result.records)
                loaded_span_s = span_s - max(loads, default=0.0)
                run = {'workers': workers, 'repeat': repeat, 'frames': frames,
                       'with_object': sum(r.get('with_object', 0) for r in result.records),
                       'wall_s': round(result.wall_s, 2),
                       'frames_per_s': round(frames / result.wall_s, 3),
                       'tasks_s': round(span_s, 2),
                       'tasks_frames_per_s': round(frames / span_s, 3),
                       'loaded_frames_per_s': round(frames / loaded_span_s, 3),
                       'model_loads': len(loads), 'model_load_s': max(loads, default=0.0),
                       # cores the workers kept busy between the first bag's start and the end
                       'cores_busy': round(sum(r['cpu_s'] for r in result.records) / span_s, 2),
                       'cpu_s_per_frame': round(sum(r['cpu_s'] for r in result.records)
                                                / max(frames, 1), 3),
                       'model_load_cpu_s': round(load_cpu_s, 2),
                       'cpu_s_per_frame_without_load': round(
                           (sum(r['cpu_s'] for r in result.records) - load_cpu_s)
                           / max(frames, 1), 3),
                       'worker_peak_rss_mib': peak,
                       'failed': result.count('failed')}
                runs.append(run)
                print(json.dumps(run), flush=True)
                if args.sample_threads:
                    print(sampler.report(), flush=True)
                shutil.rmtree(output)
    finally:
        shutil.rmtree(root, ignore_errors=True)
    medians = {key: {w: statistics.median(r[key] for r in runs if r['workers'] == w)
                     for w in args.workers}
               for key in ('frames_per_s', 'tasks_frames_per_s', 'loaded_frames_per_s',
                           'cpu_s_per_frame_without_load')}
    first = args.workers[0]
    for workers in args.workers:
        ratio = {key: f'{values[workers]:.2f} (x{values[workers] / values[first]:.2f})'
                 for key, values in medians.items()}
        print(f'{workers} worker(s), medians: {ratio["frames_per_s"]} frames/s over the '
              f'command, {ratio["tasks_frames_per_s"]} from the first bag to the last, '
              f'{ratio["loaded_frames_per_s"]} without the model load; '
              f'{ratio["cpu_s_per_frame_without_load"]} CPU s per frame', flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps({'args': vars(args), 'runs': runs,
                                               'medians': medians}, indent=1))
    return 0


# ---------------------------------------------------------------- where the CPU goes

class ProcessSampler:
    """Samples, every half second, the CPU time of each process below this one (Ray's and its
    workers') and of each of their threads, from /proc (Linux)."""

    def __init__(self, after_s: float):
        import threading
        self.after_s = after_s  # the steady part: from this long after the start
        self.first, self.last = {}, {}  # pid -> (seconds, command, cpu s, {tid: (name, cpu s)})
        self._done = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._done.set()
        self._thread.join()

    def _run(self):
        import time
        start_s = time.monotonic()
        while not self._done.wait(0.5):
            now_s = time.monotonic() - start_s
            for pid in _descendants(os.getpid()):
                try:
                    sample = (now_s, *_process_cpu(pid))
                except OSError:  # ended meanwhile
                    continue
                if now_s >= self.after_s:
                    self.first.setdefault(pid, sample)
                if pid in self.last:  # threads that ended keep their last reading
                    sample[3].update({tid: reading for tid, reading in self.last[pid][3].items()
                                      if tid not in sample[3]})
                self.last[pid] = sample

    def report(self) -> str:
        """Per process its cores over the steady part and its threads (all it had); per busy
        worker its busiest threads."""
        lines = []
        for pid in sorted(self.first, key=lambda p: self.first[p][2] - self.last[p][2]):
            (start_s, command, start_cpu, threads_a), (end_s, _, end_cpu, threads_b) = (
                self.first[pid], self.last[pid])
            span_s = max(end_s - start_s, 1e-9)
            lines.append(f'{pid:>8} {(end_cpu - start_cpu) / span_s:6.3f} cores over '
                         f'{span_s:5.1f} s, {len(threads_b):3d} threads  {command[:60]}')
            if command.startswith('ray::') and end_cpu - start_cpu > 0.5:
                used = {tid: cpu - threads_a.get(tid, ('', 0.0))[1]
                        for tid, (_, cpu) in threads_b.items()}
                for tid in sorted(used, key=used.get, reverse=True)[:4]:
                    lines.append(f'{"":>10} thread {threads_b[tid][0]:<16} '
                                 f'{used[tid] / span_s:6.3f} cores')
                if len(used) > 4:
                    lines.append(f'{"":>10} the other {len(used) - 4} threads '
                                 f'{sum(sorted(used.values())[:-4]) / span_s:6.3f} cores')
        return '\n'.join(lines)


def _descendants(root: int) -> list[int]:
    children = {}
    for entry in Path('/proc').iterdir():
        if entry.name.isdigit():
            try:
                parent = int((entry / 'stat').read_text().rsplit(')', 1)[1].split()[1])
            except OSError:
                continue
            children.setdefault(parent, []).append(int(entry.name))
    found, todo = [], [root]
    while todo:
        for child in children.get(todo.pop(), []):
            found.append(child)
            todo.append(child)
    return found


def _process_cpu(pid: int) -> tuple[str, float, dict]:
    """(command line, CPU s, {thread id: (name, CPU s)}) of a process."""
    tick = os.sysconf('SC_CLK_TCK')
    folder = Path(f'/proc/{pid}')

    def cpu_s(stat_path: Path) -> float:
        fields = stat_path.read_text().rsplit(')', 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / tick  # utime + stime

    command = (folder / 'cmdline').read_bytes().replace(b'\0', b' ').decode(errors='replace')
    threads = {}
    for task in (folder / 'task').iterdir():
        try:
            threads[int(task.name)] = ((task / 'comm').read_text().strip(),
                                       cpu_s(task / 'stat'))
        except OSError:
            continue
    return command.strip(), cpu_s(folder / 'stat'), threads


# ---------------------------------------------------------------- the machine's ceiling

CEILING_WORKLOADS = ('mlp', 'numpy', 'pipeline')


def _mlp_unit():
    """A torch MLP forward, one thread: the object network's kind of work."""
    import torch
    torch.set_num_threads(1)
    generator = torch.Generator().manual_seed(0)
    layers = torch.nn.Sequential(*[module for _ in range(4) for module in
                                   (torch.nn.Linear(256, 256), torch.nn.ReLU())]).eval()
    points = torch.rand(4096, 256, generator=generator)

    def unit():
        with torch.no_grad():
            layers(points)
    return unit


def _numpy_unit():
    """numpy on a 64^3 float32 grid (1 MiB, like the meshing grid): arithmetic and a sort."""
    import numpy as np
    grid = np.random.default_rng(0).random((64, 64, 64), np.float32)

    def unit():
        for _ in range(4):
            np.sort(np.sqrt(grid * grid + 0.5) - grid, axis=None)
    return unit


def _pipeline_unit():
    """One frame of ihoi_core's pipeline (default settings, objects on) on the sample image."""
    from ihoi_core.image_io import read_image_rgb
    from ihoi_core.settings import PipelineSettings, build_pipeline
    from ihoi_ros.make_demo_sequence import SAMPLE_IMAGE, sidecar_intrinsics
    pipeline = build_pipeline(PipelineSettings())
    image = read_image_rgb(str(SAMPLE_IMAGE))
    intrinsics = sidecar_intrinsics(str(SAMPLE_IMAGE))
    pipeline(image, intrinsics)
    return lambda: pipeline(image, intrinsics)


def _ceiling_process(workload: str, units: int, barrier, results) -> None:
    """Build the workload, wait for the others, run `units` of it; report wall and CPU s."""
    import time
    unit = {'mlp': _mlp_unit, 'numpy': _numpy_unit, 'pipeline': _pipeline_unit}[workload]()
    unit()  # warm
    barrier.wait()
    start_s, start_cpu_s = time.perf_counter(), time.process_time()
    for _ in range(units):
        unit()
    results.put((time.perf_counter() - start_s, time.process_time() - start_cpu_s))


def ceiling(workloads, processes: list[int], units: int, repeats: int) -> list[dict]:
    """Each workload in 1, 2, ... concurrent single-threaded processes (alternating per repeat):
    per run the throughput (units/s, all processes) and the CPU s per unit."""
    import multiprocessing
    context = multiprocessing.get_context('spawn')
    runs = []
    for workload in workloads:
        for repeat in range(repeats):
            for count in processes if repeat % 2 == 0 else processes[::-1]:
                barrier, results = context.Barrier(count), context.Queue()
                workers = [context.Process(target=_ceiling_process,
                                           args=(workload, units, barrier, results))
                           for _ in range(count)]
                for worker in workers:
                    worker.start()
                measured = [results.get(timeout=600) for _ in workers]
                for worker in workers:
                    worker.join()
                wall_s = max(wall for wall, _ in measured)
                run = {'workload': workload, 'processes': count, 'repeat': repeat,
                       'units_per_s': round(count * units / wall_s, 3),
                       'cpu_s_per_unit': round(sum(cpu for _, cpu in measured)
                                               / (count * units), 4)}
                runs.append(run)
                print(json.dumps(run), flush=True)
    for workload in workloads:
        rate = {count: statistics.median(r['units_per_s'] for r in runs
                                         if r['workload'] == workload
                                         and r['processes'] == count) for count in processes}
        cpu = {count: statistics.median(r['cpu_s_per_unit'] for r in runs
                                        if r['workload'] == workload
                                        and r['processes'] == count) for count in processes}
        first = processes[0]
        print(f'{workload}: ' + '; '.join(
            f'{count} process(es) {rate[count]:.2f} units/s (x{rate[count] / rate[first]:.2f}), '
            f'{cpu[count] * 1e3:.1f} ms CPU per unit (x{cpu[count] / cpu[first]:.2f})'
            for count in processes), flush=True)
    return runs


if __name__ == '__main__':
    sys.exit(main())
