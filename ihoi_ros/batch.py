"""`ihoi batch`: many bags through `ihoi bag`'s one-bag path on Ray, with Parquet tables.

Each bag is one Ray task running process_bag (bag_process.py) in a worker process; a worker
builds its pipeline once and reuses it for every bag it gets (a worker-side cache). The output
folder, marked by BATCH_MARKER, holds per bag `bags/<name>/` with the output bag (`bag/`), the
per-frame files of `ihoi bag --export` (`frames/<frame>/`: meshes, result.json, overlay.png),
the table (`frames.parquet`, ihoi_core/table.py) and the done record (`done.json`); and for the
dataset `frames.parquet` (every finished bag's rows) and `summary.json`.

Resuming: a bag whose done record says complete or partial (damaged input: the frames before the
damage) is skipped on a rerun; a failed bag is tried again (it fails fast), and a bag that was
interrupted has no record and is redone, its earlier output replaced through process_bag's own
overwrite checks. Ctrl-C stops the tasks through a stop request in the output folder (the
workers see it at their next frame: each running bag closes its output, a bag not yet started
is not started), keeps the finished bags and writes the dataset table of what is done. The
stop request is a file rather than ray.cancel: cancelling a task that is just completing
aborts Ray 2.60's driver ("Tried to complete task that was not pending"), leaving Ray running.
"""
from __future__ import annotations

import json
import os
import resource
import shutil
import sys
import tempfile
import time
from dataclasses import dataclass, field
from hashlib import sha1
from pathlib import Path

from ihoi_core.settings import PipelineSettings

BATCH_MARKER = 'batch.json'  # written first into a batch output folder: marks it as ours
DONE_RECORD = 'done.json'  # per bag, once it ended (complete, partial or failed)
FINISHED = ('complete', 'partial')  # statuses a rerun skips
BAG_SUFFIXES = ('.db3', '.mcap')
STOP_REQUEST = 'stop.request'  # in the output folder while Ctrl-C stops the workers
CANCEL_WAIT_S = 30.0  # after Ctrl-C, how long running bags get to close their outputs


class BatchInputError(ValueError):
    """Bad command-line input, found before any work: no such path, no bags, foreign output."""


@dataclass(frozen=True)
class BatchConfig:
    """What `ihoi batch` reads, writes and runs on; the bag options are `ihoi bag`'s."""

    inputs: tuple[str, ...]  # bags (folders, .db3, .mcap), folders holding bags, or globs
    output: str  # the dataset folder (created, or an earlier ihoi batch output to resume)
    workers: int = 2  # local Ray: worker processes (CPUs); ignored with `address`
    address: str = ''  # an existing Ray cluster ('auto', 'ray://host:10001'); '' = local Ray
    image_topic: str = ''
    camera_info_topic: str | None = None
    node_name: str = 'ihoi_node'
    storage: str = ''
    mesh_format: str = 'ply'
    debug_image: bool = False  # the output bags' debug_image topic (the overlay)
    skip_bad_frames: bool = False
    fx: float = 0.0
    fy: float = 0.0
    cx: float = 0.0
    cy: float = 0.0

    def __post_init__(self):
        if self.workers < 1:
            raise BatchInputError(f'--workers must be at least 1, got {self.workers}')


@dataclass(frozen=True)
class PipelineFactory:
    """Builds ihoi_core's pipeline in a worker; frozen, so equal settings share the cache."""

    settings: PipelineSettings = field(default_factory=PipelineSettings)

    def __call__(self):
        from ihoi_core.settings import build_pipeline
        return build_pipeline(self.settings)

    @property
    def reusable(self) -> bool:
        """False with tracking: MediaPipe's video state must not carry from one bag to another."""
        return not self.settings.tracking


@dataclass
class BatchResult:
    """What a run did: one record per bag (its done record, or why it has none)."""

    output: str
    records: list = field(default_factory=list)
    skipped: int = 0  # bags finished by an earlier run
    rows: int = 0  # rows of the dataset table
    wall_s: float = 0.0
    interrupted: bool = False

    def count(self, *statuses: str) -> int:
        return sum(record['status'] in statuses for record in self.records)

    @property
    def exit_code(self) -> int:
        if self.interrupted:
            return 130
        return 0 if self.count('complete') == len(self.records) else 1

    def text(self) -> str:
        """The summary table: per bag its frames, frames with a hand, status and time."""
        lines = [f'{"bag":<40} {"status":<11} {"frames":>7} {"hand":>7} {"time s":>8}  error']
        for record in self.records:
            error = record.get('error', '')
            lines.append(f'{record["bag"][:40]:<40} {record["status"]:<11} '
                         f'{record.get("frames", 0):>7} {record.get("with_hand", 0):>7} '
                         f'{record.get("wall_s", 0.0):>8.1f}  {error[:120]}')
        frames = sum(record.get('frames', 0) for record in self.records)
        lines.append(f'{len(self.records)} bags: {self.count("complete")} complete, '
                     f'{self.count("partial")} partial, {self.count("failed")} failed, '
                     f'{self.count("interrupted", "not started")} not finished '
                     f'({self.skipped} done earlier); {frames} frames, {self.rows} table rows '
                     f'in {Path(self.output) / "frames.parquet"}; {self.wall_s:.1f} s')
        return '\n'.join(lines)


def find_bags(inputs, exclude: Path | None = None) -> list[Path]:
    """The bags the inputs name, in order, each once; BatchInputError for an input that does
    not exist or holds no bag. A folder is searched for rosbag2 folders (metadata.yaml) and bare
    .db3 / .mcap files; anything under `exclude` (the output folder) is left out."""
    bags, seen = [], set()
    for text in inputs:
        if any(char in text for char in '*?['):
            import glob
            paths = [Path(p) for p in sorted(glob.glob(text, recursive=True))]
            if not paths:
                raise BatchInputError(f'{text}: matches nothing')
        else:
            paths = [Path(text)]
            if not paths[0].exists():
                raise BatchInputError(f'{text}: no such file or folder')
        found = [bag for path in paths for bag in _bags_in(path, exclude)]
        if not found:
            raise BatchInputError(f'{text}: holds no rosbag2 (a folder with metadata.yaml, or a '
                                  '.db3 / .mcap file)')
        for bag in found:
            if bag.resolve() not in seen:
                seen.add(bag.resolve())
                bags.append(bag)
    return bags


def _bags_in(path: Path, exclude: Path | None) -> list[Path]:
    excluded = exclude.resolve() if exclude is not None else None
    if excluded is not None and (path.resolve() == excluded or excluded in path.resolve().parents):
        return []
    if path.is_file():
        return [path] if path.suffix in BAG_SUFFIXES else []
    if (path / 'metadata.yaml').is_file():
        return [path]
    bags = []
    for folder, subfolders, files in os.walk(path):
        here = Path(folder)
        keep = []
        for name in sorted(subfolders):
            sub = here / name
            if excluded is not None and sub.resolve() == excluded:
                continue
            if (sub / 'metadata.yaml').is_file():
                bags.append(sub)  # a rosbag2 folder: its storage files are not bags of their own
            else:
                keep.append(name)
        subfolders[:] = keep
        bags += [here / name for name in sorted(files) if Path(name).suffix in BAG_SUFFIXES]
    return sorted(bags)


def bag_name(path: Path) -> str:
    """The bag's folder name in the dataset: its name and a hash of its absolute path (unique,
    and the same on every run)."""
    return f'{path.stem}-{sha1(str(path.resolve()).encode()).hexdigest()[:8]}'


def open_output(path: Path) -> None:
    """Create the dataset folder, or accept an earlier ihoi batch output (to resume); refuse
    anything else that is not an empty folder."""
    marker = path / BATCH_MARKER
    if path.exists() or path.is_symlink():
        if not path.is_dir() or path.is_symlink():
            raise BatchInputError(f'output {path} exists and is not a folder')
        if any(path.iterdir()):
            try:
                tool = json.loads(marker.read_text()).get('tool')
            except (OSError, ValueError, AttributeError):
                tool = None
            if tool != 'ihoi batch':
                raise BatchInputError(f'output {path} exists and is not an ihoi batch output '
                                      f'(no {BATCH_MARKER} of ihoi batch); refusing to write '
                                      'into it')
            return
    path.mkdir(parents=True, exist_ok=True)
    marker.write_text(json.dumps({'tool': 'ihoi batch',
                                  'created': time.strftime('%Y-%m-%dT%H:%M:%S')}, indent=1))


def read_record(bag_dir: Path) -> dict | None:
    try:
        return json.loads((bag_dir / DONE_RECORD).read_text())
    except (OSError, ValueError):
        return None


def run_batch(config: BatchConfig, factory=None, stream=None) -> BatchResult:
    """Process every bag of `config.inputs` that an earlier run did not finish, on Ray.

    `factory`: a frozen, picklable callable that builds the pipeline in a worker (default:
    PipelineFactory() with default settings). Raises BatchInputError before any work.
    """
    import ray

    from ihoi_core.progress import progress_bar
    factory = factory if factory is not None else PipelineFactory()
    stream = sys.stderr if stream is None else stream
    output = Path(config.output)
    bags = find_bags(config.inputs, exclude=output)
    open_output(output)
    stop_request = output / STOP_REQUEST
    stop_request.unlink(missing_ok=True)  # left by a run that died while stopping
    result = BatchResult(str(output))
    jobs = []
    for bag in bags:
        name = bag_name(bag)
        record = read_record(output / 'bags' / name)
        if record is not None and record.get('status') in FINISHED:
            result.records.append(record)
            result.skipped += 1
        else:
            jobs.append({'input': str(bag), 'bag': name})
    start_s = time.monotonic()
    # a local Ray's logs and sockets: a folder of ours under /tmp (Ray's socket paths are short)
    temp_dir = tempfile.mkdtemp(prefix='ihoi_ray_', dir='/tmp') \
        if jobs and not config.address else ''
    progress = progress_bar(len(bags), 'bag', initial=result.skipped, stream=stream)
    pending = {}
    try:
        if jobs:
            _start_ray(config, temp_dir)
        task = ray.remote(num_cpus=1, max_retries=0)(run_bag_task)
        pending = {task.remote(job, factory, config): job for job in jobs}
        frames = 0
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1, timeout=1.0)
            for ref in ready:
                record = _collect(ref, pending.pop(ref), output)
                result.records.append(record)
                frames += record.get('frames', 0)
                progress.update(1)
            elapsed = time.monotonic() - start_s
            progress.set_postfix_str(f'{frames} frames, {frames / max(elapsed, 1e-9):.1f} '
                                     f'frames/s, {result.count("failed")} failed', refresh=False)
    except KeyboardInterrupt:
        result.interrupted = True
        stop_request.touch()
        result.records += _stop(pending)
    finally:
        progress.close()
        stop_request.unlink(missing_ok=True)
        if ray.is_initialized():
            ray.shutdown()  # a local Ray stops; a cluster is only disconnected from
        if temp_dir:
            shutil.rmtree(temp_dir, ignore_errors=True)
    result.wall_s = time.monotonic() - start_s
    order = {bag_name(bag): index for index, bag in enumerate(bags)}
    result.records.sort(key=lambda record: order.get(record['bag'], len(order)))
    result.rows = _write_dataset(output, result)
    return result


def _start_ray(config: BatchConfig, temp_dir: str) -> None:
    """Connect to `config.address`, or start a local Ray with `config.workers` CPUs, its logs
    and sockets in `temp_dir`."""
    import ray
    if config.address:
        ray.init(address=config.address, log_to_driver=False, logging_level='WARNING')
    else:
        ray.init(address='local', num_cpus=config.workers, include_dashboard=False,
                 log_to_driver=False, logging_level='WARNING', _temp_dir=temp_dir)


def _collect(ref, job: dict, output: Path) -> dict:
    """A finished task's record; a worker that died gets a failed record written here."""
    import ray
    try:
        return ray.get(ref)
    except ray.exceptions.RayError as error:  # the worker process crashed or was killed
        record = {**job, 'status': 'failed', 'error': f'{type(error).__name__}: '
                  f'{str(error).splitlines()[0] if str(error) else ""}'}
        _write_record(output / 'bags' / job['bag'], record)
        return record


def _stop(pending: dict) -> list[dict]:
    """Ctrl-C, after the stop request was made: wait a while for the tasks to end (running bags
    close their outputs, the others return at once); the rest go with Ray's shutdown."""
    import ray
    records = []
    deadline = time.monotonic() + CANCEL_WAIT_S
    while pending and time.monotonic() < deadline:
        ready, _ = ray.wait(list(pending), num_returns=1, timeout=1.0)
        for ref in ready:
            job = pending.pop(ref)
            try:
                records.append(ray.get(ref))
            except ray.exceptions.RayError as error:  # a worker that died (SIGINT to all)
                records.append({**job, 'status': 'interrupted',
                                'error': type(error).__name__})
    return records + [{**job, 'status': 'interrupted'} for job in pending.values()]


def _write_dataset(output: Path, result: BatchResult) -> int:
    """The dataset table (every finished bag's rows, in input order) and summary.json."""
    from ihoi_core.table import concatenate_tables
    parts = [output / 'bags' / record['bag'] / 'frames.parquet' for record in result.records
             if record['status'] in FINISHED]
    temporary = output / 'frames.parquet.tmp'
    rows = concatenate_tables([part for part in parts if part.is_file()], temporary)
    temporary.replace(output / 'frames.parquet')
    (output / 'summary.json').write_text(json.dumps(
        {'bags': len(result.records), 'complete': result.count('complete'),
         'partial': result.count('partial'), 'failed': result.count('failed'),
         'rows': rows, 'records': result.records}, indent=1))
    return rows


# ---------------------------------------------------------------- worker side

_PIPELINES: dict = {}  # factory -> pipeline, per worker process: the model loads once


def run_bag_task(job: dict, factory, config: BatchConfig) -> dict:
    """One bag in a Ray worker: process_bag into bags/<name>/, its table and its done record
    (none when interrupted). Every error becomes the record's status 'failed' and its text."""
    bag_dir = Path(config.output) / 'bags' / job['bag']
    stop_request = Path(config.output) / STOP_REQUEST
    if stop_request.exists():
        return {**job, 'status': 'not started'}
    record = {**job, 'status': 'failed', 'error': '', 'worker_pid': os.getpid(),
              'started_unix_s': round(time.time(), 3), 'model_load_s': 0.0}
    start_s, start_cpu_s = time.monotonic(), _cpu_s()
    try:
        if factory in _PIPELINES:
            pipeline = _PIPELINES[factory]
        else:
            pipeline = factory()
            record['model_load_s'] = round(time.monotonic() - start_s, 3)
            if getattr(factory, 'reusable', True):
                _PIPELINES[factory] = pipeline
        try:
            record.update(_process(job, pipeline, config, bag_dir, stop_request))
        finally:
            if factory not in _PIPELINES and hasattr(pipeline, 'close'):
                pipeline.close()
    except KeyboardInterrupt:
        record.update(status='interrupted', error='interrupted (Ctrl-C)')
    except Exception as error:  # noqa: BLE001 (any failure of one bag is that bag's record)
        record['error'] = f'{type(error).__name__}: {error}'
    record['wall_s'] = round(time.monotonic() - start_s, 3)  # the model load included
    record['ended_unix_s'] = round(time.time(), 3)
    record['cpu_s'] = round(_cpu_s() - start_cpu_s, 3)  # all the worker's threads
    record['worker_peak_rss_mib'] = round(
        resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1)
    if record['status'] != 'interrupted':
        _write_record(bag_dir, record)
    return record


def _process(job: dict, pipeline, config: BatchConfig, bag_dir: Path,
             stop_request: Path) -> dict:
    from ihoi_core.table import frame_rows, write_table
    from ihoi_ros.bag_io import BagReader
    from ihoi_ros.bag_process import BagProcessConfig, choose_topics, process_bag
    with BagReader(job['input']) as reader:  # the topic choice, with the bag's topics named
        try:
            choose_topics(reader.topics, config.image_topic, config.camera_info_topic)
        except ValueError as error:
            topics = ', '.join(f'{name} ({topic.msgtype})'
                               for name, topic in sorted(reader.topics.items()))
            raise ValueError(f'{error}; the bag\'s topics: {topics or "none"}') from None
    bag_dir.mkdir(parents=True, exist_ok=True)
    (bag_dir / DONE_RECORD).unlink(missing_ok=True)  # a failed attempt's record
    (bag_dir / 'frames.parquet').unlink(missing_ok=True)  # an earlier attempt's table
    rows = []
    relative = f'bags/{job["bag"]}/frames'

    def on_frame(frame, message, header, result):
        if stop_request.exists():  # Ctrl-C in the driver: process_bag closes its outputs
            raise KeyboardInterrupt
        stamp_ns = int(header.stamp.sec) * 10**9 + int(header.stamp.nanosec)
        rows.extend(frame_rows(job['bag'], frame, stamp_ns, message.timestamp_ns, result,
                               f'{relative}/{frame:06d}', config.mesh_format))

    bag_config = BagProcessConfig(
        input=job['input'], output=str(bag_dir / 'bag'), image_topic=config.image_topic,
        camera_info_topic=config.camera_info_topic, node_name=config.node_name,
        storage=config.storage, export_dir=str(bag_dir / 'frames'),
        mesh_format=config.mesh_format, debug_image=config.debug_image,
        skip_bad_frames=config.skip_bad_frames, overwrite=True, fx=config.fx, fy=config.fy,
        cx=config.cx, cy=config.cy)
    with open(os.devnull, 'w') as quiet:  # the dataset has one progress display, the driver's
        summary = process_bag(bag_config, pipeline, progress_stream=quiet, on_frame=on_frame)
    if summary.status == 'interrupted':
        raise KeyboardInterrupt
    temporary = bag_dir / 'frames.parquet.tmp'
    write_table(temporary, rows)
    temporary.replace(bag_dir / 'frames.parquet')
    values = summary.to_dict()
    return {'status': summary.status, 'error': summary.error, 'rows': len(rows),
            **{key: values[key] for key in ('image_topic', 'frames', 'frames_total',
                                            'with_hand', 'with_object', 'bad_frames',
                                            'frames_per_s', 'notes')}}


def _cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def _write_record(bag_dir: Path, record: dict) -> None:
    bag_dir.mkdir(parents=True, exist_ok=True)
    temporary = bag_dir / (DONE_RECORD + '.tmp')
    temporary.write_text(json.dumps(record, indent=1))
    temporary.replace(bag_dir / DONE_RECORD)



# ---------------------------------------------------------------- command line

def add_parser(subparsers) -> None:
    """`ihoi batch`, with `ihoi bag`'s topic, export and pipeline flags."""
    from ihoi_core.cli import add_detector_args, add_pipeline_args
    from ihoi_ros.cli import add_bag_io_args
    p = subparsers.add_parser(
        'batch', help='many rosbag2s on Ray -> output bags, meshes and Parquet tables',
        description='Run `ihoi bag` on every bag of the inputs as Ray tasks (a local Ray by '
        'default, started and stopped here; --address for a cluster), with per-frame meshes '
        'and a Parquet table per bag and for the dataset (docs/batch.md). A rerun resumes: '
        'finished bags are skipped.')
    p.add_argument('inputs', nargs='+', metavar='INPUT',
                   help='rosbag2 folder, .db3 / .mcap file, folder of bags, or a glob')
    p.add_argument('-o', '--output', required=True, help='dataset folder (created or resumed)')
    p.add_argument('--workers', type=int, default=2,
                   help='local Ray: worker processes, one CPU each (default 2)')
    p.add_argument('--address', default='',
                   help="an existing Ray cluster ('auto' or ray://HOST:10001); the output "
                   'folder must be shared storage that every node sees')
    add_bag_io_args(p)
    p.add_argument('--debug-image', action='store_true',
                   help='also write /<node-name>/debug_image (the overlay) into the output bags')
    add_detector_args(p)
    add_pipeline_args(p)
    p.set_defaults(func=cmd_batch)


def cmd_batch(args) -> int:
    from ihoi_core.cli import pipeline_settings
    values = dict(
        inputs=tuple(args.inputs), output=args.output, workers=args.workers,
        address=args.address, image_topic=args.image_topic,
        camera_info_topic=args.camera_info_topic, node_name=args.node_name,
        storage=args.storage, mesh_format=args.mesh_format, debug_image=args.debug_image,
        skip_bad_frames=args.skip_bad_frames, fx=args.fx or 0.0, fy=args.fy or 0.0,
        cx=args.cx or 0.0, cy=args.cy or 0.0)
    try:
        config = BatchConfig(**values)
        result = run_batch(config, PipelineFactory(pipeline_settings(args)))
    except BatchInputError as error:
        print(f'ihoi batch: error: {error}', file=sys.stderr)
        return 2
    except ConnectionError as error:  # --address: no cluster there
        print(f'ihoi batch: error: cannot reach the Ray cluster {args.address}: {error}',
              file=sys.stderr)
        return 1
    print(result.text())
    return result.exit_code
