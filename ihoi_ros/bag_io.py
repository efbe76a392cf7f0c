"""Reading and writing rosbag2 (sqlite3 or MCAP) with `rosbags`, tolerant of damaged input.

No rclpy here: messages stay CDR bytes. `BagReader` opens a rosbag2 folder, or a bare `.db3` or
`.mcap` file, through rosbags. When that fails (a truncated or damaged file, a recorder killed
before it wrote `metadata.yaml` or the MCAP summary), it falls back to scanning the storage file
record by record and yields every message up to the damage, then raises `BagError` naming the
first message it could not read. `BagWriter` writes a rosbag2 folder (version 9) and keeps it
readable up to the last message written even when the run stops on an error: callers close it in
a `finally` (rosbags' own context manager would abort, leaving no metadata.yaml).
"""
from __future__ import annotations

import mmap
import sqlite3
import struct
import time
import zlib
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Iterator

STORAGES = ('sqlite3', 'mcap')
_STORAGE_SUFFIX = {'.db3': 'sqlite3', '.mcap': 'mcap'}
_MCAP_MAGIC = b'\x89MCAP0\r\n'
_FLUSH_PERIOD_S = 1.0  # a sqlite3 output is committed at least this often


class BagError(RuntimeError):
    """A bag that cannot be read (from some message on) or written; the message says where."""


@dataclass(frozen=True)
class Topic:
    """One topic of a bag."""

    name: str
    msgtype: str  # e.g. 'sensor_msgs/msg/Image'
    msgdef: str = ''  # the recorded message definition (ros2msg or ros2idl text), '' if none
    digest: str = ''  # RIHS01 type hash, '' if the bag has none
    qos: tuple = ()  # rosbags Qos profiles the recorded publisher offered
    count: int | None = None  # messages according to the bag's index; None when not known


@dataclass(frozen=True)
class BagMessage:
    """One recorded message, still serialized."""

    index: int  # 0-based position in the order read
    topic: Topic
    timestamp_ns: int  # the bag's receive (log) time
    data: bytes  # CDR, as recorded


def storage_of(path: Path) -> str:
    """'sqlite3' or 'mcap' for a bag folder or storage file; '' when it cannot tell."""
    path = Path(path)
    if path.is_file():
        return _STORAGE_SUFFIX.get(path.suffix, '')
    found = {_STORAGE_SUFFIX[p.suffix] for p in path.glob('*') if p.suffix in _STORAGE_SUFFIX}
    return found.pop() if len(found) == 1 else ''


class BagReader:
    """The messages of a rosbag2, in recorded order; see the module docstring for damage."""

    def __init__(self, path: str | Path):
        from rosbags.rosbag2 import Reader
        self.path = Path(path)
        if not self.path.exists():
            raise FileNotFoundError(f'bag not found: {self.path}')
        self.storage = storage_of(self.path)
        self.recovery = ''  # why the bag is scanned record by record ('' when read normally)
        self._reader = None
        self._scan = None
        errors = []
        for candidate in self._candidates():
            try:
                reader = Reader(candidate)
                reader.open()
            except Exception as error:  # noqa: BLE001 (rosbags, apsw, yaml, OS errors alike)
                errors.append(f'{candidate.name}: {error or type(error).__name__}')
                continue
            self._reader = reader
            if errors:
                self.recovery = f'read {candidate.name} directly ({"; ".join(errors)})'
            break
        if self._reader is None:
            self._open_scan(errors)

    def _candidates(self) -> list[Path]:
        """The bag itself, then (for a folder) its one storage file, which rosbags reads alone."""
        if self.path.is_file():
            return [self.path]
        files = sorted(p for p in self.path.glob('*') if p.suffix in _STORAGE_SUFFIX)
        if len(files) > 1:
            return [self.path]  # a split bag: only its metadata.yaml orders the files
        return [self.path, *files]

    def _open_scan(self, errors: list[str]) -> None:
        storage_file = self._candidates()[-1]
        if storage_file.is_dir():
            raise BagError(f'cannot open bag {self.path}: {"; ".join(errors)}')
        scanner = {'.db3': _SqliteScan, '.mcap': _McapScan}.get(storage_file.suffix)
        if scanner is None:
            raise BagError(f'cannot open bag {self.path}: unknown storage {storage_file.suffix}')
        try:
            self._scan = scanner(storage_file)
        except BagError as error:
            raise BagError(f'cannot open bag {self.path}: {error} (rosbags: {errors[-1]})'
                           ) from None
        damage = getattr(self._scan, 'damage', '')
        self.recovery = (f'{storage_file.name} cannot be opened normally ({errors[-1]}); '
                         'reading it record by record up to the damage'
                         + (f' ({damage})' if damage else ''))

    @property
    def topics(self) -> dict[str, Topic]:
        """Topic name -> Topic (for a scanned bag: the topics seen before any damage)."""
        if self._scan is not None:
            return dict(self._scan.topics)
        topics = {}
        for conn in self._reader.connections:
            known = topics.get(conn.topic)
            count = conn.msgcount + (known.count if known else 0)
            topics[conn.topic] = Topic(conn.topic, conn.msgtype, conn.msgdef.data, conn.digest,
                                       tuple(conn.ext.offered_qos_profiles), count)
        return topics

    def messages(self, topics: set[str] | None = None) -> Iterator[BagMessage]:
        """Messages of `topics` (None: all). Raises BagError at the first unreadable message."""
        source = self._scan.messages() if self._scan is not None else self._read()
        index, last = 0, None
        while True:
            try:
                topic, timestamp_ns, data = next(source)
            except StopIteration:
                break
            except Exception as error:  # noqa: BLE001 (whatever the storage layer raises)
                raise BagError(self._damage_text(index, last, error)) from error
            if topics is None or topic.name in topics:
                yield BagMessage(index, topic, timestamp_ns, bytes(data))
            last = (topic.name, timestamp_ns)
            index += 1
        if self._scan is not None:  # the storage was damaged even if everything up to EOF read
            raise BagError(self._damage_text(index, last, self._scan.end_problem))

    def _read(self) -> Iterator[tuple[Topic, int, bytes]]:
        topics = self.topics
        for conn, timestamp_ns, data in self._reader.messages():
            yield topics[conn.topic], timestamp_ns, data

    def _damage_text(self, index: int, last, error) -> str:
        after = ('no message could be read' if last is None else
                 f'the last good one is message {index} on {last[0]} at t={_seconds(last[1])}')
        return (f'bag {self.path} is damaged: message {index + 1} cannot be read ({error}); '
                f'{after}')

    def close(self) -> None:
        if self._reader is not None:
            self._reader.close()
        if self._scan is not None:
            self._scan.close()

    def __enter__(self) -> 'BagReader':
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class _SqliteScan:
    """A damaged .db3 read row by row (rowid order = the order recorded) until a bad page.

    `PRAGMA writable_schema` lets SQLite open a file shorter than its header says (read-only
    here: nothing is written).
    """

    def __init__(self, path: Path):
        self.path = path
        self.end_problem = 'the database file is damaged or truncated (its header does not ' \
                           'match its size); messages after this point are lost'
        try:
            self._db = sqlite3.connect(f'file:{path}?mode=ro', uri=True)
            self._db.execute('PRAGMA writable_schema=ON')
            self.topics = self._read_topics()
        except sqlite3.Error as error:
            raise BagError(f'cannot open bag {path} even record by record: {error}') from None

    def _read_topics(self) -> dict[str, Topic]:
        columns = {row[1] for row in self._db.execute('PRAGMA table_info(topics)')}
        digest = 'type_description_hash' if 'type_description_hash' in columns else "''"
        qos = 'offered_qos_profiles' if 'offered_qos_profiles' in columns else "''"
        msgdefs = {}
        if self._db.execute("SELECT name FROM sqlite_master WHERE name='message_definitions'"
                            ).fetchone():
            msgdefs = dict(self._db.execute(
                'SELECT topic_type, encoded_message_definition FROM message_definitions'))
        self._by_id = {}
        for topic_id, name, msgtype, qos_text, hash_text in self._db.execute(
                f'SELECT id, name, type, {qos}, {digest} FROM topics ORDER BY id'):
            self._by_id[topic_id] = Topic(name, msgtype, msgdefs.get(msgtype, ''), hash_text,
                                          tuple(_parse_qos(qos_text)))
        return {topic.name: topic for topic in self._by_id.values()}

    def messages(self) -> Iterator[tuple[Topic, int, bytes]]:
        for topic_id, timestamp_ns, data in self._db.execute(
                'SELECT topic_id, timestamp, data FROM messages ORDER BY id'):
            if topic_id in self._by_id:
                yield self._by_id[topic_id], timestamp_ns, data

    def close(self) -> None:
        self._db.close()


class _McapScan:
    """A damaged .mcap read record by record from its start (no summary or footer needed).

    Messages inside a chunk that the file ends in are still read when the chunk is uncompressed
    (rosbags' default); a compressed chunk is only usable whole.
    """

    def __init__(self, path: Path):
        self.path = path
        self.end_problem = ''
        self._file = path.open('rb')
        try:
            self._buf = mmap.mmap(self._file.fileno(), 0, access=mmap.ACCESS_READ)
        except ValueError:  # an empty file
            self._file.close()
            raise BagError(f'bag {path} is empty') from None
        if self._buf[:8] != _MCAP_MAGIC:
            magic = self._buf[:8].hex()
            self.close()
            raise BagError(f'{path} is not an MCAP file or is damaged at byte 0 (magic {magic}, '
                           f'expected {_MCAP_MAGIC.hex()})')
        self._schemas: dict[int, tuple[str, str]] = {}
        self._channels: dict[int, Topic] = {}
        self.topics: dict[str, Topic] = {}
        self._counts: dict[str, int] = {}
        self.damage = ''  # where the file breaks, '' when it reads to its end
        try:
            for topic, _, _ in self._records(with_data=False):
                self._counts[topic.name] = self._counts.get(topic.name, 0) + 1
        except _Damage as damage:
            self.damage = str(damage)
        if self.damage and not self.topics:
            self.close()
            raise BagError(f'{path} is damaged: {self.damage}; no topic could be read before it')
        self.topics = {name: _replace_count(topic, self._counts.get(name, 0))
                       for name, topic in self.topics.items()}

    def messages(self) -> Iterator[tuple[Topic, int, bytes]]:
        try:
            yield from self._records(with_data=True)
        except _Damage as damage:
            raise BagError(str(damage)) from None

    def _records(self, with_data: bool) -> Iterator[tuple[Topic, int, bytes]]:
        """Messages of the top level and of the chunks; raises _Damage where the file breaks."""
        buf, pos, size = self._buf, 8, len(self._buf)
        while pos < size:
            if pos + 9 > size:
                raise _Damage(f'the file ends inside a record header at byte {pos}')
            opcode, length = buf[pos], struct.unpack_from('<Q', buf, pos + 1)[0]
            start, end = pos + 9, pos + 9 + length
            if pos == 8 and opcode != 0x01:
                raise _Damage(f'the MCAP header record at byte 8 is damaged (opcode '
                              f'0x{opcode:02X}, expected 0x01)')
            if opcode == 0x00 or 0x10 <= opcode < 0x80:  # reserved: not a record start
                raise _Damage(f'damaged record at byte {pos} (invalid opcode 0x{opcode:02X})')
            if opcode in (0x02, 0x0F):  # footer, data end: everything after is the summary
                self.end_problem = 'the MCAP summary after the data is damaged'
                return
            if end > size:
                if opcode == 0x06:
                    yield from self._chunk(start, size, with_data, truncated=True)
                raise _Damage(f'the file ends inside a {_RECORD_NAMES.get(opcode, "record")} '
                              f'record at byte {pos} ({size - start} of {length} bytes present: '
                              'truncated, or its length is damaged)')
            if opcode == 0x06:
                yield from self._chunk(start, end, with_data, truncated=False)
            else:
                found = self._record(opcode, start, end, with_data)
                if found is not None:
                    yield found
            pos = end
        self.end_problem = f'the file ends at byte {size} without an MCAP footer: truncated'

    def _chunk(self, start: int, end: int, with_data: bool, truncated: bool):
        buf = self._buf
        if end - start < 28 + 4:
            raise _Damage(f'the file ends inside a chunk header at byte {start}')
        _, _, raw_size, crc = struct.unpack_from('<QQQI', buf, start)
        name_len = struct.unpack_from('<I', buf, start + 28)[0]
        compression = bytes(buf[start + 32:start + 32 + name_len]).decode()
        data_start = start + 32 + name_len + 8
        data_len = struct.unpack_from('<Q', buf, data_start - 8)[0] if data_start <= end else 0
        if compression == '':
            records = buf[data_start:min(end, data_start + data_len)]
            if not truncated and crc and zlib.crc32(records) != crc:
                raise _Damage(f'chunk at byte {start - 9} fails its checksum')
        elif truncated:
            raise _Damage(f'the file ends inside a {compression}-compressed chunk at byte '
                          f'{start - 9}; its messages are lost')
        else:
            records = _decompress(bytes(buf[data_start:data_start + data_len]), compression,
                                  raw_size, crc, start - 9)
        pos, size = 0, len(records)
        while pos < size:
            if pos + 9 > size:
                raise _Damage(f'the file ends inside chunk at byte {start - 9}')
            opcode, length = records[pos], struct.unpack_from('<Q', records, pos + 1)[0]
            if pos + 9 + length > size:
                raise _Damage(f'the file ends inside a {_RECORD_NAMES.get(opcode, "record")} '
                              f'record in the chunk at byte {start - 9}')
            found = self._record(opcode, pos + 9, pos + 9 + length, with_data, records)
            if found is not None:
                yield found
            pos += 9 + length

    def _record(self, opcode: int, start: int, end: int, with_data: bool, buf=None):
        buf = self._buf if buf is None else buf
        if opcode == 0x03:  # schema
            schema_id = struct.unpack_from('<H', buf, start)[0]
            name, pos = _string(buf, start + 2)
            encoding, pos = _string(buf, pos)
            data_len = struct.unpack_from('<I', buf, pos)[0]
            self._schemas[schema_id] = (name, bytes(buf[pos + 4:pos + 4 + data_len]).decode())
        elif opcode == 0x04:  # channel
            channel_id, schema_id = struct.unpack_from('<HH', buf, start)
            topic_name, pos = _string(buf, start + 4)
            _, pos = _string(buf, pos)  # message encoding (cdr)
            metadata = _string_map(buf, pos)
            msgtype, msgdef = self._schemas.get(schema_id, ('', ''))
            topic = Topic(topic_name, msgtype, msgdef, '',
                          tuple(_parse_qos(metadata.get('offered_qos_profiles', ''))))
            self._channels[channel_id] = self.topics.get(topic_name, topic)
            self.topics.setdefault(topic_name, topic)
        elif opcode == 0x05:  # message
            channel_id, _, log_time = struct.unpack_from('<HIQ', buf, start)
            topic = self._channels.get(channel_id)
            if topic is None:
                raise _Damage(f'message at byte {start - 9} refers to unknown channel '
                              f'{channel_id}')
            data = bytes(buf[start + 22:end]) if with_data else b''
            return topic, log_time, data
        return None

    def close(self) -> None:
        self._buf.close()
        self._file.close()


class _Damage(Exception):
    pass


_RECORD_NAMES = {0x01: 'header', 0x03: 'schema', 0x04: 'channel', 0x05: 'message', 0x06: 'chunk',
                 0x07: 'message index', 0x09: 'attachment'}


def _string(buf, pos: int) -> tuple[str, int]:
    length = struct.unpack_from('<I', buf, pos)[0]
    return bytes(buf[pos + 4:pos + 4 + length]).decode(), pos + 4 + length


def _string_map(buf, pos: int) -> dict[str, str]:
    end = pos + 4 + struct.unpack_from('<I', buf, pos)[0]
    pos, result = pos + 4, {}
    while pos < end:
        key, pos = _string(buf, pos)
        result[key], pos = _string(buf, pos)
    return result


def _decompress(data: bytes, compression: str, raw_size: int, crc: int, offset: int) -> bytes:
    try:
        if compression == 'zstd':
            from rosbags.rosbag2.storage_mcap import zstd
            raw = zstd.decompress(data)
        elif compression == 'lz4':
            from rosbags.rosbag2.storage_mcap import lz4_decompress
            raw = lz4_decompress(data)
        else:
            raise _Damage(f'chunk at byte {offset} has unknown compression {compression!r}')
    except _Damage:
        raise
    except Exception as error:  # noqa: BLE001 (decompressor errors)
        raise _Damage(f'chunk at byte {offset} cannot be decompressed: {error}') from None
    if len(raw) != raw_size or (crc and zlib.crc32(raw) != crc):
        raise _Damage(f'chunk at byte {offset} fails its size or checksum')
    return raw


def _parse_qos(text) -> list:
    if not text:
        return []
    from rosbags.rosbag2.metadata import parse_qos
    try:
        return parse_qos(text)
    except Exception:  # noqa: BLE001 (QoS is informative only: an odd profile is dropped)
        return []


def _replace_count(topic: Topic, count: int) -> Topic:
    return Topic(topic.name, topic.msgtype, topic.msgdef, topic.digest, topic.qos, count)


def _seconds(timestamp_ns: int) -> str:
    return f'{timestamp_ns // 10**9}.{timestamp_ns % 10**9:09d} s'


@lru_cache(maxsize=1)
def jazzy_typestore():
    """rosbags' typestore of ROS 2 Jazzy's standard messages (msgdefs and type hashes)."""
    from rosbags.typesys import Stores, get_typestore
    return get_typestore(Stores.ROS2_JAZZY)


def type_hash(msgtype: str, msgdef: str = '') -> str:
    """RIHS01 hash of `msgtype`: Jazzy's, else computed from the recorded definition; '' if
    neither is known."""
    store = jazzy_typestore()
    if msgtype in store.types:
        return store.hash_rihs01(msgtype)
    if not msgdef:
        return ''
    from rosbags.typesys import Stores, get_types_from_idl, get_types_from_msg, get_typestore
    scratch = get_typestore(Stores.ROS2_JAZZY)
    try:
        if msgdef.startswith('=' * 80 + '\nIDL: ') or msgdef.lstrip().startswith('module'):
            types = {}
            for part in msgdef.split('=' * 80 + '\n'):
                if part.strip():
                    types.update(get_types_from_idl(part.split('\n', 1)[1]
                                                    if part.startswith('IDL: ') else part))
        else:
            types = get_types_from_msg(msgdef, msgtype)
        scratch.register(types)
        return scratch.hash_rihs01(msgtype)
    except Exception:  # noqa: BLE001 (an unparsable definition: no hash)
        return ''


class BagWriter:
    """A rosbag2 folder being written; topics are added on first use.

    `close()` writes metadata.yaml; call it in a `finally` so a run stopped by an error leaves a
    readable bag. A sqlite3 bag is also committed every `_FLUSH_PERIOD_S` seconds, so even a
    killed run leaves a .db3 that `BagReader` reads (without metadata.yaml) up to that point.
    """

    def __init__(self, path: str | Path, storage: str = 'sqlite3'):
        from rosbags.rosbag2 import StoragePlugin, Writer
        if storage not in STORAGES:
            raise ValueError(f'storage must be one of {STORAGES}, got {storage!r}')
        self.path = Path(path)
        self.storage = storage
        plugin = StoragePlugin.SQLITE3 if storage == 'sqlite3' else StoragePlugin.MCAP
        self._writer = Writer(self.path, version=9, storage_plugin=plugin)
        self._writer.open()
        self._connections = {}
        self._last_flush_s = time.monotonic()
        self.counts: dict[str, int] = {}

    def add_topic(self, name: str, msgtype: str, msgdef: str = '', digest: str = '',
                  qos: tuple = ()) -> None:
        """Register a topic (before its first message; a second call is ignored).

        Without `msgdef` the Jazzy typestore's definition is used. Raises BagError when the type
        is unknown there and no definition is given.
        """
        if name in self._connections:
            return
        store = jazzy_typestore()
        if not msgdef:
            if msgtype not in store.types:
                raise BagError(f'cannot write topic {name}: no definition of {msgtype}')
            msgdef, _ = store.generate_msgdef(msgtype, ros_version=2)
        digest = digest or type_hash(msgtype, msgdef)
        if not digest:
            raise BagError(f'cannot write topic {name}: no type hash for {msgtype}')
        self._connections[name] = self._writer.add_connection(
            name, msgtype, msgdef=msgdef, rihs01=digest, offered_qos_profiles=list(qos))
        self.counts[name] = 0

    def has_topic(self, name: str) -> bool:
        return name in self._connections

    def write(self, topic: str, timestamp_ns: int, data: bytes) -> None:
        """Append one serialized message to a registered topic."""
        self._writer.write(self._connections[topic], int(timestamp_ns), data)
        self.counts[topic] += 1
        if time.monotonic() - self._last_flush_s > _FLUSH_PERIOD_S:
            self.flush()

    def flush(self) -> None:
        """Commit what was written (sqlite3; an MCAP bag writes its chunks as they fill)."""
        connection = getattr(self._writer.storage, 'conn', None)  # rosbags' sqlite3 connection
        if isinstance(connection, sqlite3.Connection):
            connection.commit()
        self._last_flush_s = time.monotonic()

    def close(self, custom_data: dict[str, str] | None = None) -> None:
        """Write the index and metadata.yaml (with `custom_data`, e.g. the run's status)."""
        if self._writer.storage is None:
            return
        for key, value in (custom_data or {}).items():
            self._writer.set_custom_data(key, str(value))
        self._writer.close()
        if self.storage == 'mcap':
            for storage_file in self.path.glob('*.mcap'):
                write_mcap_chunk_crcs(storage_file)


def write_mcap_chunk_crcs(path: Path) -> int:
    """Write the CRC32 of each uncompressed chunk whose CRC field is 0; returns how many.

    rosbags 0.11.9's MCAP writer has no option for checksums and writes 0 ("none") in every
    chunk; its reader and `_McapScan` check a non-zero one, so byte flips in the messages are
    then found. The field's place is fixed by the MCAP format (24 bytes into the chunk record).
    """
    updated = 0
    with path.open('r+b') as file, mmap.mmap(file.fileno(), 0) as buf:
        pos, size = 8, len(buf)
        while pos + 9 <= size:
            opcode, length = buf[pos], struct.unpack_from('<Q', buf, pos + 1)[0]
            start = pos + 9
            if opcode in (0x02, 0x0F) or start + length > size:  # the summary follows
                break
            if opcode == 0x06:
                crc, name_len = struct.unpack_from('<II', buf, start + 24)
                data_start = start + 32 + name_len + 8
                data_len = struct.unpack_from('<Q', buf, data_start - 8)[0]
                if crc == 0 and name_len == 0:  # no compression
                    struct.pack_into('<I', buf, start + 24,
                                     zlib.crc32(buf[data_start:data_start + data_len]))
                    updated += 1
            pos = start + length
        buf.flush()
    return updated
