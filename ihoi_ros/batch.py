"""`ihoi batch`: many bags through `ihoi bag`'s one-bag path on Ray, with Parquet tables.

Each bag, or with `chunk_frames` each chunk of a long bag, is one Ray task running process_bag
(bag_process.py) in a worker process; a worker builds its pipeline once and reuses it for every
task it gets (a worker-side cache). The output folder, marked by BATCH_MARKER, holds per bag
`bags/<name>/` with the output bag (`bag/`), the per-frame files of `ihoi bag --export`
(`frames/<frame>/`: meshes, result.json, overlay.png), the table (`frames.parquet`,
ihoi_core/table.py) and the done record (`done.json`); and for the dataset `frames.parquet`
(every finished bag's rows) and `summary.json`. The chunks of a bag write the same into
`bags/<name>/chunks/<chunk>/`; once all are done a merge task joins them into what one task
would have written (up to the first chunk that ended partial) and removes them.

Resuming: a bag whose done record says complete or partial (damaged input: the frames before the
damage) is skipped on a rerun; a failed bag is tried again (it fails fast), and a bag that was
interrupted has no record and is redone, its earlier output replaced through process_bag's own
overwrite checks. Ctrl-C stops the tasks through a stop request in the output folder (the
workers see it at their next frame: each running bag closes its output, a bag not yet started
is not started), keeps the finished bags and writes the dataset table of what is done. The
stop request is a file rather than ray.cancel: cancelling a task that is just completing
aborts Ray 2.60's driver ("Tried to complete task that was not pending"), leaving Ray running.
A chunk is resumed on its own: a rerun redoes only the chunks without a finished record.
"""
from __future__ import annotations

import json
import os
import resource
import shutil
import sys
import tempfile
import time
from dataclasses import asdict, dataclass, field
from hashlib import sha1
from pathlib import Path

from ihoi_core.settings import PipelineSettings

BATCH_MARKER = 'batch.json'  # written first into a batch output folder: marks it as ours
DONE_RECORD = 'done.json'  # per bag, once it ended (complete, partial or failed)
FINISHED = ('complete', 'partial')  # statuses a rerun skips
BAG_SUFFIXES = ('.db3', '.mcap')
STOP_REQUEST = 'stop.request'  # in the output folder while Ctrl-C stops the workers
CANCEL_WAIT_S = 30.0  # after Ctrl-C, how long running bags get to close their outputs
BAG_SUMMARY = 'bag_summary.json'  # per chunk: its BagSummary with every frame's timings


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
    depth_topic: str = ''
    depth_scale: float = 0.0
    depth_tolerance_s: float = 0.02
    chunk_frames: int = 0  # images per task of a long bag; 0 = one task per bag
    # images a chunk runs before its first one, unwritten: the Marker ids (and, with tracks, a
    # start for the tracks and their smoothing) carried over from the previous chunk
    chunk_lead_in: int = 1

    def __post_init__(self):
        if self.workers < 1:
            raise BatchInputError(f'--workers must be at least 1, got {self.workers}')
        if self.chunk_frames < 0 or self.chunk_lead_in < 0:
            raise BatchInputError('--chunk-frames and --chunk-lead-in must be 0 or more')


@dataclass(frozen=True)
class PipelineFactory:
    """Builds ihoi_core's pipeline in a worker; frozen, so equal settings share the cache."""

    settings: PipelineSettings = field(default_factory=PipelineSettings)

    def __call__(self):
        from ihoi_core.settings import build_pipeline
        return build_pipeline(self.settings)

    @property
    def reusable(self) -> bool:
        """False with MediaPipe's video mode (`tracking`): its state must not carry from one
        task to the next. The video layer's state (tracks, fusion) is per task already."""
        return not self.settings.tracking

    def video_config(self):
        """Track ids, smoothing and fusion over a bag's frames, as `ihoi bag` has them."""
        return self.settings.video_config()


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


def plan_chunks(bag: Path, config: BatchConfig) -> tuple[list[tuple[int, int | None]], int]:
    """The frame ranges (first, stop; None = to the end) of a bag's tasks and its image count
    (0 = unknown): one range for the whole bag unless `chunk_frames` splits it. A bag whose
    image count cannot be read here is one task, which reports what is wrong with it."""
    if not config.chunk_frames:
        return [(0, None)], 0
    from ihoi_ros.bag_io import BagReader
    from ihoi_ros.bag_process import choose_topics
    try:
        with BagReader(bag) as reader:
            topics = reader.topics
            colour = {name: t for name, t in topics.items() if name != config.depth_topic}
            image_topic, _ = choose_topics(colour, config.image_topic, config.camera_info_topic)
            count = topics[image_topic].count or 0
    except Exception:  # noqa: BLE001 (the task gives the bag its error)
        return [(0, None)], 0
    starts = list(range(0, count, config.chunk_frames))
    if len(starts) < 2:
        return [(0, None)], count
    return [(first, first + config.chunk_frames) for first in starts[:-1]] + [(starts[-1], None)
                                                                           ], count


@dataclass
class _BagPlan:
    """One bag of this run: its tasks and the records they returned (or an earlier run left)."""

    job: dict  # input, bag, frames_total
    chunks: list  # (first, stop) per task
    records: dict = field(default_factory=dict)  # chunk -> record

    def chunk_job(self, chunk: int) -> dict:
        first, stop = self.chunks[chunk]
        return {**self.job, 'chunk': chunk, 'chunks': len(self.chunks), 'first_frame': first,
                'stop_frame': stop}

    def chunk_dir(self, output: Path, chunk: int) -> Path:
        return output / 'bags' / self.job['bag'] / 'chunks' / f'{chunk:04d}'


def _plan(bags: list[Path], config: BatchConfig, output: Path, result: BatchResult):
    """(plans by bag name, chunk jobs to run, names of bags whose chunks only need joining) for
    the bags an earlier run did not finish; the finished ones' records go into `result`."""
    plans, jobs, merges = {}, [], []
    for bag in bags:
        name = bag_name(bag)
        record = read_record(output / 'bags' / name)
        if record is not None and record.get('status') in FINISHED:
            result.records.append(record)
            result.skipped += 1
            continue
        chunks, count = plan_chunks(bag, config)
        plan = plans[name] = _BagPlan({'input': str(bag), 'bag': name, 'frames_total': count},
                                      chunks)
        for chunk in range(len(chunks)):
            job = plan.chunk_job(chunk)
            earlier = read_record(plan.chunk_dir(output, chunk)) if len(chunks) > 1 else None
            if earlier is not None and earlier.get('status') in FINISHED and all(
                    earlier.get(key) == job[key] for key in ('first_frame', 'stop_frame')):
                plan.records[chunk] = earlier  # a chunk an earlier run finished
            else:
                jobs.append(job)
        if len(plan.records) == len(chunks):
            merges.append(name)
    return plans, jobs, merges


def run_batch(config: BatchConfig, factory=None, stream=None) -> BatchResult:
    """Process every bag of `config.inputs` that an earlier run did not finish, on Ray.

    `factory`: a frozen, picklable callable that builds the pipeline in a worker (default:
    PipelineFactory() with default settings); its `video_config()`, if it has one, gives the
    track ids, smoothing and fusion over each bag's frames. Raises BatchInputError before any
    work.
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
    plans, jobs, merges = _plan(bags, config, output, result)
    start_s = time.monotonic()
    # a local Ray's logs and sockets: a folder of ours under /tmp (Ray's socket paths are short)
    temp_dir = tempfile.mkdtemp(prefix='ihoi_ray_', dir='/tmp') \
        if (jobs or merges) and not config.address else ''
    progress = progress_bar(len(bags), 'bag', initial=result.skipped, stream=stream)
    pending = {}
    try:
        if jobs or merges:
            _start_ray(config, temp_dir)
        task = ray.remote(num_cpus=1, max_retries=0)(run_bag_task)
        merge = ray.remote(num_cpus=1, max_retries=0)(merge_bag_task)
        pending = {task.remote(job, factory, config): job for job in jobs}
        pending.update({merge.remote(plans[name].job, plans[name].chunks, config):
                        {**plans[name].job, 'merge': True} for name in merges})
        frames = 0
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1, timeout=1.0)
            for ref in ready:
                job = pending.pop(ref)
                frames += _ended(job, _collect(ref, job, output, plans), plans, result, output,
                                 lambda plan: pending.setdefault(
                                     merge.remote(plan.job, plan.chunks, config),
                                     {**plan.job, 'merge': True}))
                progress.update(len(result.records) - progress.n)
            elapsed = time.monotonic() - start_s
            progress.set_postfix_str(f'{frames} frames, {frames / max(elapsed, 1e-9):.1f} '
                                     f'frames/s, {result.count("failed")} failed', refresh=False)
    except KeyboardInterrupt:
        result.interrupted = True
        stop_request.touch()
        for job, record in _stop(pending):
            _ended(job, record, plans, result, output, lambda plan: None)
    finally:
        progress.close()
        stop_request.unlink(missing_ok=True)
        if ray.is_initialized():
            ray.shutdown()  # a local Ray stops; a cluster is only disconnected from
        if temp_dir:
            shutil.rmtree(temp_dir, ignore_errors=True)
    for plan in plans.values():  # bags an interruption left unfinished
        if len(plan.chunks) == 1:  # the task's own record: it may have ended while stopping
            result.records.append(plan.records.get(0, {**plan.job, 'status': 'interrupted'}))
            continue
        started = any(record['status'] != 'not started' for record in plan.records.values())
        result.records.append({**plan.job, 'status': 'interrupted' if started else 'not started'})
    result.wall_s = time.monotonic() - start_s
    order = {bag_name(bag): index for index, bag in enumerate(bags)}
    result.records.sort(key=lambda record: order.get(record['bag'], len(order)))
    result.rows = _write_dataset(output, result)
    return result


def _ended(job: dict, record: dict, plans: dict, result: BatchResult, output: Path,
           merge) -> int:
    """Take a task's record: a bag's (its one task, or the merge of its chunks) goes into
    `result`; a chunk's into its plan, and once all chunks have one, `merge(plan)` joins them,
    or the bag fails with its first failed chunk. Returns the frames the task did."""
    plan = plans.get(job['bag'])
    if plan is None:
        return 0
    if job.get('merge') or len(plan.chunks) == 1:
        if job.get('merge') and record['status'] not in (*FINISHED, 'failed'):
            return 0  # a merge stopped by Ctrl-C: the bag stays interrupted
        result.records.append(record)
        del plans[job['bag']]
        return 0 if job.get('merge') else record.get('frames', 0)
    plan.records[job['chunk']] = record
    if len(plan.records) == len(plan.chunks):
        failed = _failed_chunk(plan)
        if failed is None:
            merge(plan)
        elif failed['status'] == 'failed':  # a rerun redoes that chunk, then joins
            result.records.append(_write_record(output / 'bags' / job['bag'], {
                **plan.job, 'status': 'failed', 'chunks': len(plan.chunks),
                'error': f'chunk {failed["chunk"]}: {failed.get("error", "")}'}))
            del plans[job['bag']]
    return record.get('frames', 0)


def _failed_chunk(plan: _BagPlan) -> dict | None:
    """The first chunk without a finished record before the first partial one (None: the
    chunks can be merged)."""
    for chunk in range(len(plan.chunks)):
        record = plan.records[chunk]
        if record['status'] not in FINISHED:
            return {'chunk': chunk, **record}
        if record['status'] == 'partial':
            return None
    return None


def _start_ray(config: BatchConfig, temp_dir: str) -> None:
    """Connect to `config.address`, or start a local Ray with `config.workers` CPUs, its logs
    and sockets in `temp_dir`."""
    import ray
    if config.address:
        ray.init(address=config.address, log_to_driver=False, logging_level='WARNING')
    else:
        ray.init(address='local', num_cpus=config.workers, include_dashboard=False,
                 log_to_driver=False, logging_level='WARNING', _temp_dir=temp_dir)


def _collect(ref, job: dict, output: Path, plans: dict) -> dict:
    """A finished task's record; a worker that died gets a failed record written here."""
    import ray
    try:
        return ray.get(ref)
    except ray.exceptions.RayError as error:  # the worker process crashed or was killed
        plan = plans[job['bag']]
        folder = (output / 'bags' / job['bag'] if job.get('merge') or len(plan.chunks) == 1
                  else plan.chunk_dir(output, job['chunk']))
        return _write_record(folder, {**job, 'status': 'failed', 'error': (
            f'{type(error).__name__}: {str(error).splitlines()[0] if str(error) else ""}')})


def _stop(pending: dict) -> list[tuple[dict, dict]]:
    """Ctrl-C, after the stop request was made: wait a while for the tasks to end (running bags
    close their outputs, the others return at once); the rest go with Ray's shutdown.
    Returns (job, record) per task."""
    import ray
    ended = []
    deadline = time.monotonic() + CANCEL_WAIT_S
    while pending and time.monotonic() < deadline:
        ready, _ = ray.wait(list(pending), num_returns=1, timeout=1.0)
        for ref in ready:
            job = pending.pop(ref)
            try:
                ended.append((job, ray.get(ref)))
            except ray.exceptions.RayError as error:  # a worker that died (SIGINT to all)
                ended.append((job, {**job, 'status': 'interrupted',
                                    'error': type(error).__name__}))
    return ended + [(job, {**job, 'status': 'interrupted'}) for job in pending.values()]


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
    """One bag, or one chunk of it, in a Ray worker: process_bag into bags/<name>/ (a chunk:
    bags/<name>/chunks/<chunk>/), its table and its done record (none when interrupted).
    Every error becomes the record's status 'failed' and its text."""
    bag_dir = Path(config.output) / 'bags' / job['bag']
    if job['chunks'] > 1:
        bag_dir = bag_dir / 'chunks' / f'{job["chunk"]:04d}'
    stop_request = Path(config.output) / STOP_REQUEST
    if stop_request.exists():
        return {**job, 'status': 'not started'}
    record = {**job, 'status': 'failed', 'error': '', 'worker_pid': os.getpid(),
              'started_unix_s': round(time.time(), 3), 'model_load_s': 0.0,
              'model_load_cpu_s': 0.0}
    start_s, start_cpu_s = time.monotonic(), _cpu_s()
    try:
        _one_thread_per_library()
        if factory in _PIPELINES:
            pipeline = _PIPELINES[factory]
        else:
            pipeline = factory()
            record['model_load_s'] = round(time.monotonic() - start_s, 3)
            record['model_load_cpu_s'] = round(_cpu_s() - start_cpu_s, 3)
            if getattr(factory, 'reusable', True):
                _PIPELINES[factory] = pipeline
        try:
            video_config = factory.video_config() if hasattr(factory, 'video_config') else None
            record.update(_process(job, pipeline, video_config, config, bag_dir, stop_request))
        finally:
            if factory not in _PIPELINES and hasattr(pipeline, 'close'):
                pipeline.close()
    except KeyboardInterrupt:
        record.update(status='interrupted', error='interrupted (Ctrl-C)')
    except Exception as error:  # noqa: BLE001 (any failure of one bag is that bag's record)
        record['error'] = f'{type(error).__name__}: {error}'
    record['wall_s'] = round(time.monotonic() - start_s, 3)  # the model load included
    record['ended_unix_s'] = round(time.time(), 3)
    record['cpu_s'] = round(_cpu_s() - start_cpu_s, 3)  # all the worker's threads, load included
    record['worker_peak_rss_mib'] = round(
        resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1)
    if record['status'] != 'interrupted':
        _write_record(bag_dir, record)
    return record


def _one_thread_per_library() -> None:
    """OpenCV's pool and torch's inter-op pool at one thread, as a worker has one CPU (Ray
    sets OMP_NUM_THREADS=1 for a 1-CPU task, and PipelineSettings torch's intra-op threads)."""
    import cv2
    import torch
    cv2.setNumThreads(1)
    torch.set_num_threads(1)
    if torch.get_num_interop_threads() != 1:
        try:
            torch.set_num_interop_threads(1)
        except RuntimeError:  # torch ran parallel work in this process already: it stays
            pass


def _process(job: dict, pipeline, video_config, config: BatchConfig, bag_dir: Path,
             stop_request: Path) -> dict:
    from ihoi_core.table import frame_rows, write_table
    from ihoi_ros.bag_io import BagReader
    from ihoi_ros.bag_process import BagProcessConfig, choose_topics, process_bag
    with BagReader(job['input']) as reader:  # the topic choice, with the bag's topics named
        try:
            colour = {name: t for name, t in reader.topics.items() if name != config.depth_topic}
            choose_topics(colour, config.image_topic, config.camera_info_topic)
        except ValueError as error:
            topics = ', '.join(f'{name} ({topic.msgtype})'
                               for name, topic in sorted(reader.topics.items()))
            raise ValueError(f'{error}; the bag\'s topics: {topics or "none"}') from None
    bag_dir.mkdir(parents=True, exist_ok=True)
    for name in (DONE_RECORD, 'frames.parquet', BAG_SUMMARY):  # a failed attempt's
        (bag_dir / name).unlink(missing_ok=True)
    if job['chunks'] == 1:  # the chunks of an earlier run with --chunk-frames
        shutil.rmtree(bag_dir / 'chunks', ignore_errors=True)
    rows = []
    relative = f'bags/{job["bag"]}/frames'  # where the meshes are once the chunks are merged

    def on_frame(frame, message, header, result):
        if stop_request.exists():  # Ctrl-C in the driver: process_bag closes its outputs
            raise KeyboardInterrupt
        stamp_ns = int(header.stamp.sec) * 10**9 + int(header.stamp.nanosec)
        rows.extend(frame_rows(job['bag'], frame, stamp_ns, message.timestamp_ns, result,
                               f'{relative}/{frame:06d}', config.mesh_format, job['chunk']))

    bag_config = BagProcessConfig(
        input=job['input'], output=str(bag_dir / 'bag'), image_topic=config.image_topic,
        camera_info_topic=config.camera_info_topic, node_name=config.node_name,
        storage=config.storage, export_dir=str(bag_dir / 'frames'),
        mesh_format=config.mesh_format, debug_image=config.debug_image,
        skip_bad_frames=config.skip_bad_frames, overwrite=True, fx=config.fx, fy=config.fy,
        cx=config.cx, cy=config.cy, depth_topic=config.depth_topic,
        depth_scale=config.depth_scale, depth_tolerance_s=config.depth_tolerance_s,
        first_frame=job['first_frame'], stop_frame=job['stop_frame'],
        lead_in_frames=config.chunk_lead_in if job['chunk'] else 0)
    with open(os.devnull, 'w') as quiet:  # the dataset has one progress display, the driver's
        summary = process_bag(bag_config, pipeline, progress_stream=quiet, on_frame=on_frame,
                              video_config=video_config)
    if summary.status == 'interrupted':
        raise KeyboardInterrupt
    temporary = bag_dir / 'frames.parquet.tmp'
    write_table(temporary, rows)
    temporary.replace(bag_dir / 'frames.parquet')
    if job['chunks'] > 1:  # the merge joins the chunks' summaries, every frame's timings too
        (bag_dir / BAG_SUMMARY).write_text(json.dumps(asdict(summary)))
    return _record_of(summary, len(rows))


def _record_of(summary, rows: int) -> dict:
    values = summary.to_dict()
    return {'status': summary.status, 'error': summary.error, 'rows': rows,
            **{key: values[key] for key in ('image_topic', 'frames', 'frames_total',
                                            'with_hand', 'with_object', 'bad_frames',
                                            'frames_per_s', 'notes')}}


def merge_bag_task(job: dict, chunks: list, config: BatchConfig) -> dict:
    """Join a bag's chunks (bags/<name>/chunks/) into what one task would have written in
    bags/<name>/, up to the first chunk that ended partial; then remove the chunks. An error
    gives a failed record (the chunks stay, and a rerun merges again)."""
    bag_dir = Path(config.output) / 'bags' / job['bag']
    try:
        return _merge(job, chunks, bag_dir)
    except Exception as error:  # noqa: BLE001 (any failure is the bag's record)
        return _write_record(bag_dir, {
            **{key: value for key, value in job.items() if key != 'merge'}, 'status': 'failed',
            'chunks': len(chunks), 'error': f'joining the chunks: {type(error).__name__}: '
            f'{error}'})


def _merge(job: dict, chunks: list, bag_dir: Path) -> dict:
    from ihoi_core.table import concatenate_tables
    from ihoi_ros.bag_process import BagSummary
    folders = [bag_dir / 'chunks' / f'{chunk:04d}' for chunk in range(len(chunks))]
    records, summaries = [], []
    for folder in folders:
        records.append(read_record(folder))
        summaries.append(BagSummary(**json.loads((folder / BAG_SUMMARY).read_text())))
        if records[-1]['status'] == 'partial':  # a whole-bag run stops there
            break
    used = folders[:len(records)]
    summary = _joined_summary(summaries, job, bag_dir)
    _join_bags([folder / 'bag' for folder in used], bag_dir / 'bag', summary)
    _join_frames([folder / 'frames' for folder in used], bag_dir / 'frames', summary)
    temporary = bag_dir / 'frames.parquet.tmp'
    rows = concatenate_tables([folder / 'frames.parquet' for folder in used], temporary)
    temporary.replace(bag_dir / 'frames.parquet')
    record = {**{key: value for key, value in job.items() if key != 'merge'},
              'chunks': len(chunks), **_record_of(summary, rows),
              'started_unix_s': min(r['started_unix_s'] for r in records),
              'ended_unix_s': round(time.time(), 3),
              **{key: round(sum(r[key] for r in records), 3)
                 for key in ('wall_s', 'cpu_s', 'model_load_s', 'model_load_cpu_s')},
              'worker_peak_rss_mib': max(r['worker_peak_rss_mib'] for r in records)}
    _write_record(bag_dir, record)
    shutil.rmtree(bag_dir / 'chunks')
    return record


def _joined_summary(summaries: list, job: dict, bag_dir: Path):
    """One BagSummary of the chunks' (in order), as a whole-bag run would have it."""
    from ihoi_ros.bag_process import BagSummary
    last = summaries[-1]
    joined = BagSummary(job['input'], str(bag_dir / 'bag'), str(bag_dir / 'frames'),
                        last.image_topic, last.camera_info_topic,
                        frames_total=job['frames_total'] or None, status=last.status,
                        error=last.error)
    for part in summaries:
        for key in ('frames', 'with_hand', 'with_object', 'bad_frames', 'messages_copied',
                    'wall_s'):
            setattr(joined, key, getattr(joined, key) + getattr(part, key))
        joined.pipeline_ms += part.pipeline_ms
        joined.frame_ms += part.frame_ms
        joined.notes += [note for note in part.notes if note not in joined.notes]
    return joined


def _join_bags(parts: list[Path], path: Path, summary) -> None:
    """The chunks' output bags, one after the other, as one bag (replacing an earlier join)."""
    from ihoi_ros.bag_io import BagReader, BagWriter
    from ihoi_ros.bag_process import check_output, output_bag_metadata
    _delete(check_output(path, True, True, Path(summary.input)))
    with BagReader(parts[0]) as first:
        storage = first.storage or 'sqlite3'
    writer = BagWriter(path, storage)
    try:
        for part in parts:
            with BagReader(part) as reader:
                for message in reader.messages():
                    topic = message.topic
                    writer.add_topic(topic.name, topic.msgtype, topic.msgdef, topic.digest,
                                     topic.qos)
                    writer.write(topic.name, message.timestamp_ns, message.data)
    finally:
        writer.close(output_bag_metadata(summary.input, summary))


def _join_frames(parts: list[Path], path: Path, summary) -> None:
    """The chunks' per-frame folders (hard links) in one export folder, with the run marker
    of the first chunk and the joined summary."""
    from ihoi_ros.bag_process import RUN_MARKER, check_output
    _delete(check_output(path, True, False, Path(summary.input)))
    path.mkdir(parents=True)
    (path / RUN_MARKER).write_text((parts[0] / RUN_MARKER).read_text())
    for part in parts:
        for frame in sorted(entry for entry in part.iterdir() if entry.is_dir()):
            shutil.copytree(frame, path / frame.name, copy_function=os.link)
    (path / 'summary.json').write_text(json.dumps(summary.to_dict(), indent=1))


def _delete(paths: list[Path]) -> None:
    """check_output's list, deepest first."""
    for path in paths:
        if path.is_dir():
            path.rmdir()
        else:
            path.unlink()


def _cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def _write_record(folder: Path, record: dict) -> dict:
    folder.mkdir(parents=True, exist_ok=True)
    temporary = folder / (DONE_RECORD + '.tmp')
    temporary.write_text(json.dumps(record, indent=1))
    temporary.replace(folder / DONE_RECORD)
    return record


# ---------------------------------------------------------------- command line

def add_parser(subparsers) -> None:
    """`ihoi batch`, with `ihoi bag`'s topic, depth, export, pipeline and video flags."""
    from ihoi_core.cli import add_detector_args, add_pipeline_args, add_video_args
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
    p.add_argument('--chunk-frames', type=int, default=0, metavar='N',
                   help='split bags of more than N images into tasks of N images each, joined '
                   'again when all are done (default 0: one task per bag)')
    p.add_argument('--chunk-lead-in', type=int, default=1, metavar='N',
                   help='images a chunk runs, unwritten, before its first one (default 1: the '
                   'Marker ids carried over; with --tracks, more gives the tracks a start)')
    add_bag_io_args(p)
    p.add_argument('--debug-image', action='store_true',
                   help='also write /<node-name>/debug_image (the overlay) into the output bags')
    add_detector_args(p)
    add_pipeline_args(p)
    add_video_args(p)
    p.set_defaults(func=cmd_batch)


def batch_config(args) -> BatchConfig:
    """The BatchConfig of parsed `ihoi batch` flags (BatchInputError for bad values)."""
    return BatchConfig(
        inputs=tuple(args.inputs), output=args.output, workers=args.workers,
        address=args.address, image_topic=args.image_topic,
        camera_info_topic=args.camera_info_topic, node_name=args.node_name,
        storage=args.storage, mesh_format=args.mesh_format, debug_image=args.debug_image,
        skip_bad_frames=args.skip_bad_frames, fx=args.fx or 0.0, fy=args.fy or 0.0,
        cx=args.cx or 0.0, cy=args.cy or 0.0, depth_topic=args.depth_topic,
        depth_scale=args.depth_scale, depth_tolerance_s=args.depth_tolerance_s,
        chunk_frames=args.chunk_frames, chunk_lead_in=args.chunk_lead_in)


def cmd_batch(args) -> int:
    from ihoi_core.cli import pipeline_settings
    try:
        result = run_batch(batch_config(args), PipelineFactory(pipeline_settings(args)))
    except BatchInputError as error:
        print(f'ihoi batch: error: {error}', file=sys.stderr)
        return 2
    except ConnectionError as error:  # --address: no cluster there
        print(f'ihoi batch: error: cannot reach the Ray cluster {args.address}: {error}',
              file=sys.stderr)
        return 1
    print(result.text())
    return result.exit_code
