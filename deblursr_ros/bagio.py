"""Reading and writing bags with rosbags, without ROS: rosbag2 sqlite3, rosbag2 MCAP and ROS 1
.bag are read as ROS 2 CDR bytes (ROS 1 messages are converted, so they can be published as they
are); ``BagWriter`` writes rosbag2 (MCAP or sqlite3) with the event message types registered.

It copes with bags that rosbags alone does not open, like test_events_2 (an empty
``storage_identifier`` in metadata.yaml and an embedded IDL schema rosbags cannot parse): the
event types are registered from ``deblursr_ros.msgdefs`` and MCAP records are read directly with
the ``mcap`` package, sqlite3 ones with the standard library.

    with open_bag(path) as bag:
        bag.topics()  # {'/event_camera/events': 'event_camera_msgs/msg/EventPacket'}
        for topic, msgtype, t_ns, raw in bag.messages():
            msg = bag.deserialize(raw, msgtype)

    with BagWriter(path) as bag:
        bag.write('/event_camera/exposure', 'std_msgs/msg/Int32', t_ns, bag.int32(5000))
"""

from __future__ import annotations

import sqlite3
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from numpy.typing import NDArray

from deblursr_ros.closing import Closing
from deblursr_ros.msgdefs import typestore as event_typestore

__all__ = ['BagError', 'BagReader', 'BagWriter', 'TopicInfo', 'open_bag']

_IDL_SEPARATOR = '=' * 80 + '\n'


class BagError(ValueError):
    """A bag that cannot be found, recognized or read."""


@dataclass(frozen=True)
class TopicInfo:
    """A topic of a bag: its type, message count and recorded QoS (the rosbag2 YAML text, '' if
    unknown)."""

    name: str
    msgtype: str
    count: int
    offered_qos: str = ''


class BagReader(Closing):
    """An open bag. Use ``open_bag(path)``; close it (or use ``with``) when done."""

    def __init__(self, path: Path, storage: str, typestore: Any, backend: Any) -> None:
        self.path = path
        self.storage = storage  # 'sqlite3', 'mcap' or 'ros1'
        self.typestore = typestore
        self._backend = backend

    def topic_infos(self) -> dict[str, TopicInfo]:
        """{topic name: TopicInfo}."""
        return dict(self._backend.topic_infos)

    def topics(self) -> dict[str, str]:
        """{topic name: ROS 2 message type name}."""
        return {name: info.msgtype for name, info in self._backend.topic_infos.items()}

    def messages(
        self, topics: Iterable[str] | None = None
    ) -> Iterator[tuple[str, str, int, bytes | memoryview]]:
        """(topic, msgtype, record time ns, ROS 2 CDR bytes) in record order, optionally only for
        ``topics``."""
        wanted = None if topics is None else set(topics)
        if wanted is not None:
            unknown = wanted - set(self._backend.topic_infos)
            if unknown:
                raise BagError(
                    f'topic(s) {sorted(unknown)} not in {self.path}; its topics are '
                    f'{sorted(self._backend.topic_infos)}'
                )
        return self._backend.messages(wanted)

    def deserialize(self, raw: bytes | memoryview, msgtype: str) -> Any:
        """A rosbags message object from CDR bytes of ``msgtype``."""
        return self.typestore.deserialize_cdr(raw, msgtype)

    def close(self) -> None:
        self._backend.close()


def open_bag(path: str | Path) -> BagReader:
    """Open a rosbag2 folder (sqlite3 or MCAP), a single .mcap or .db3 file, or a ROS 1 .bag."""
    path = Path(path)
    if not path.exists():
        raise BagError(f'bag {path} does not exist: pass a rosbag2 folder, a .mcap/.db3 or a .bag')
    store = event_typestore()
    if path.is_file() and path.suffix == '.bag':
        return BagReader(path, 'ros1', store, _Ros1Backend(path, store))
    if path.is_dir():
        backend = _try_rosbags_rosbag2(path, store)
        if backend is not None:
            return BagReader(path, backend.storage, store, backend)
    files = [path] if path.is_file() else _rosbag2_files(path)
    suffixes = {f.suffix for f in files}
    if suffixes == {'.mcap'}:
        return BagReader(path, 'mcap', store, _McapBackend(files, store))
    if suffixes == {'.db3'}:
        return BagReader(path, 'sqlite3', store, _SqliteBackend(files, store))
    raise BagError(
        f'{path} holds no single kind of bag file (found {sorted(suffixes) or "none"}): expected '
        '.mcap or .db3 files (rosbag2) or a .bag file (ROS 1)'
    )


class BagWriter(Closing):
    """Writes a rosbag2 (MCAP by default, or sqlite3) message by message; connections are added per
    topic on first use. Messages are rosbags message objects or already serialized CDR bytes."""

    def __init__(self, path: str | Path, storage: str = 'mcap', typestore: Any = None) -> None:
        from rosbags.rosbag2 import StoragePlugin, Writer

        plugins = {'mcap': StoragePlugin.MCAP, 'sqlite3': StoragePlugin.SQLITE3}
        if storage not in plugins:
            raise ValueError(f'bag storage must be one of {sorted(plugins)}, got {storage!r}')
        self.path = Path(path)
        if self.path.exists():
            raise FileExistsError(
                f'{self.path} exists: rosbag2 writes a new folder; remove it or choose another '
                'output path'
            )
        self.typestore = typestore if typestore is not None else event_typestore()
        self.counts: dict[str, int] = {}
        self._connections: dict[str, Any] = {}
        self._writer = Writer(self.path, version=9, storage_plugin=plugins[storage])
        self._writer.open()

    def write(self, topic: str, msgtype: str, t_ns: int, message: Any) -> None:
        """Write `message` (a message object or CDR bytes) on `topic` with record time `t_ns`."""
        connection = self._connections.get(topic)
        if connection is None:
            connection = self._writer.add_connection(topic, msgtype, typestore=self.typestore)
            self._connections[topic] = connection
            self.counts[topic] = 0
        elif connection.msgtype != msgtype:
            raise ValueError(
                f'topic {topic} carries {connection.msgtype}, not {msgtype}: write each type to '
                'its own topic'
            )
        if isinstance(message, (bytes, bytearray, memoryview)):
            data = bytes(message)
        else:
            data = self.typestore.serialize_cdr(message, msgtype)
        self._writer.write(connection, int(t_ns), data)
        self.counts[topic] += 1

    # Message builders (rosbags message classes of this typestore).
    def header(self, stamp_ns: int, frame_id: str) -> Any:
        types = self.typestore.types
        sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
        return types['std_msgs/msg/Header'](
            stamp=types['builtin_interfaces/msg/Time'](sec=sec, nanosec=nanosec), frame_id=frame_id
        )

    def image(self, stamp_ns: int, frame_id: str, fields: Any) -> Any:
        """sensor_msgs/Image from deblursr_ros.images.ImageFields (or anything with its
        attributes)."""
        return self.typestore.types['sensor_msgs/msg/Image'](
            header=self.header(stamp_ns, frame_id),
            height=int(fields.height),
            width=int(fields.width),
            encoding=str(fields.encoding),
            is_bigendian=int(fields.is_bigendian),
            step=int(fields.step),
            data=np.frombuffer(bytes(fields.data), np.uint8),
        )

    def int32(self, value: int) -> Any:
        return self.typestore.types['std_msgs/msg/Int32'](data=int(value))

    def event_packet(
        self,
        stamp_ns: int,
        frame_id: str,
        height: int,
        width: int,
        seq: int,
        time_base: int,
        encoding: str,
        payload: NDArray[np.uint8] | bytes,
    ) -> Any:
        return self.typestore.types['event_camera_msgs/msg/EventPacket'](
            header=self.header(stamp_ns, frame_id),
            height=int(height),
            width=int(width),
            seq=int(seq),
            time_base=int(time_base),
            encoding=encoding,
            is_bigendian=False,
            events=np.frombuffer(bytes(payload), np.uint8),
        )

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()
            self._writer = None


def _rosbag2_files(folder: Path) -> list[Path]:
    """The storage files of a rosbag2 folder: from metadata.yaml where it lists them, else every
    .mcap / .db3 file in it (metadata's storage id is not trusted: it may be empty)."""
    meta = folder / 'metadata.yaml'
    if meta.exists():
        info = (yaml.safe_load(meta.read_text()) or {}).get('rosbag2_bagfile_information', {})
        listed = [folder / name for name in info.get('relative_file_paths') or []]
        if listed and all(f.exists() for f in listed):
            return listed
    return sorted(p for p in folder.iterdir() if p.suffix in ('.mcap', '.db3'))


def _register_definition(store: Any, msgtype: str, fmt: str, text: str) -> None:
    """Add a bag's embedded definition of ``msgtype`` unless the typestore knows it already
    (ours are trusted first; a definition rosbags cannot parse is skipped: its messages then
    fail in ``deserialize`` with rosbags' error)."""
    if msgtype in store.types or not text:
        return
    from rosbags.typesys import get_types_from_idl, get_types_from_msg

    try:
        if fmt in ('ros2msg', 'msg'):
            types = get_types_from_msg(text, msgtype)
        else:
            types = {}
            parts = text.split(_IDL_SEPARATOR)[1:] if text.startswith(_IDL_SEPARATOR) else [text]
            for part in parts:
                body = part.split('\n', 1)[1] if part.startswith('IDL: ') else part
                types.update(get_types_from_idl(body))
        store.register({k: v for k, v in types.items() if k not in store.types})
    except Exception:  # noqa: BLE001 - an unparsable schema must not stop reading the bag
        return


def _try_rosbags_rosbag2(folder: Path, store: Any) -> _RosbagsBackend | None:
    """rosbags' own rosbag2 reader (handles compression and every metadata version), or None
    where it fails, e.g. on an empty storage id: then the files are read directly."""
    from rosbags.rosbag2 import Reader

    try:
        reader = Reader(folder)
        reader.open()
    except Exception:  # noqa: BLE001 - any failure: fall back to reading the files directly
        return None
    return _RosbagsBackend(reader, store)


class _RosbagsBackend:
    def __init__(self, reader: Any, store: Any) -> None:
        from rosbags.interfaces import MessageDefinitionFormat

        self._reader = reader
        folder = Path(reader.path)
        self.storage = 'mcap' if any(folder.glob('*.mcap')) else 'sqlite3'
        infos: dict[str, TopicInfo] = {}
        for conn in reader.connections:
            fmt = 'msg' if conn.msgdef.format == MessageDefinitionFormat.MSG else 'idl'
            if conn.msgdef.format != MessageDefinitionFormat.NONE:
                _register_definition(store, conn.msgtype, fmt, conn.msgdef.data)
            qos = getattr(conn.ext, 'offered_qos_profiles', '')
            old = infos.get(conn.topic)
            count = conn.msgcount + (old.count if old else 0)
            infos[conn.topic] = TopicInfo(conn.topic, conn.msgtype, count, _qos_text(qos))
        self.topic_infos = infos

    def messages(self, wanted: set[str] | None) -> Iterator[tuple[str, str, int, bytes]]:
        conns = [c for c in self._reader.connections if wanted is None or c.topic in wanted]
        for conn, t_ns, raw in self._reader.messages(connections=conns):
            yield conn.topic, conn.msgtype, t_ns, raw

    def close(self) -> None:
        self._reader.close()


def _qos_text(qos: Any) -> str:
    """rosbags gives QoS as a list of profiles (or the YAML text): keep text, else ''."""
    return qos if isinstance(qos, str) else ''


class _McapBackend:
    def __init__(self, files: list[Path], store: Any) -> None:
        from mcap.reader import make_reader

        self._files = files
        self._make_reader = make_reader
        infos: dict[str, TopicInfo] = {}
        for file in files:
            with file.open('rb') as stream:
                summary = make_reader(stream).get_summary()
            if summary is None:
                raise BagError(f'{file} has no MCAP summary section; re-index it (mcap recover)')
            counts = summary.statistics.channel_message_counts if summary.statistics else {}
            for cid, channel in summary.channels.items():
                schema = summary.schemas.get(channel.schema_id)
                if schema is None:
                    continue
                _register_definition(store, schema.name, schema.encoding, schema.data.decode())
                old = infos.get(channel.topic)
                infos[channel.topic] = TopicInfo(
                    channel.topic,
                    schema.name,
                    counts.get(cid, 0) + (old.count if old else 0),
                    channel.metadata.get('offered_qos_profiles', ''),
                )
        self.topic_infos = infos

    def messages(self, wanted: set[str] | None) -> Iterator[tuple[str, str, int, bytes]]:
        for file in self._files:
            with file.open('rb') as stream:
                reader = self._make_reader(stream)
                for schema, channel, message in reader.iter_messages(
                    topics=None if wanted is None else sorted(wanted), log_time_order=True
                ):
                    yield channel.topic, schema.name, message.log_time, message.data

    def close(self) -> None:
        pass


class _SqliteBackend:
    def __init__(self, files: list[Path], store: Any) -> None:
        self._files = files
        infos: dict[str, TopicInfo] = {}
        for file in files:
            with _connect(file) as db:
                columns = {row[1] for row in db.execute('PRAGMA table_info(topics)')}
                qos = 'offered_qos_profiles' if 'offered_qos_profiles' in columns else "''"
                rows = db.execute(
                    f'SELECT t.name, t.type, {qos}, (SELECT COUNT(*) FROM messages m '
                    'WHERE m.topic_id = t.id) FROM topics t'
                ).fetchall()
                if 'message_definitions' in {
                    r[0] for r in db.execute("SELECT name FROM sqlite_master WHERE type='table'")
                }:
                    for name, fmt, text in db.execute(
                        'SELECT topic_type, encoding, encoded_message_definition '
                        'FROM message_definitions'
                    ):
                        _register_definition(store, name, fmt, text)
            for name, msgtype, offered, count in rows:
                old = infos.get(name)
                infos[name] = TopicInfo(name, msgtype, count + (old.count if old else 0), offered)
        self.topic_infos = infos

    def messages(self, wanted: set[str] | None) -> Iterator[tuple[str, str, int, bytes]]:
        for file in self._files:
            with _connect(file) as db:
                query = (
                    'SELECT t.name, t.type, m.timestamp, m.data FROM messages m '
                    'JOIN topics t ON m.topic_id = t.id ORDER BY m.timestamp, m.id'
                )
                for name, msgtype, t_ns, data in db.execute(query):
                    if wanted is None or name in wanted:
                        yield name, msgtype, int(t_ns), data

    def close(self) -> None:
        pass


def _connect(file: Path) -> sqlite3.Connection:
    try:
        return sqlite3.connect(f'file:{file}?mode=ro&immutable=1', uri=True)
    except sqlite3.Error as err:
        raise BagError(f'cannot open {file} as sqlite3: {err}') from None


class _Ros1Backend:
    """ROS 1 bags: messages deserialized with the bag's own definitions and re-serialized as ROS 2
    CDR of the same-named ROS 2 type (fields matched by name; ROS 1's Header.seq is dropped)."""

    def __init__(self, path: Path, store: Any) -> None:
        from rosbags.rosbag1 import Reader
        from rosbags.typesys import Stores, get_types_from_msg, get_typestore

        self._reader = Reader(path)
        self._reader.open()
        self._store = store
        self._ros1 = get_typestore(Stores.ROS1_NOETIC)
        infos: dict[str, TopicInfo] = {}
        for conn in self._reader.connections:
            types = get_types_from_msg(conn.msgdef.data, conn.msgtype)
            self._ros1.register(types)
            # a type ROS 2 does not know: take the bag's definition (its Header becomes ROS 2's)
            _register_definition(store, conn.msgtype, 'msg', conn.msgdef.data)
            old = infos.get(conn.topic)
            count = conn.msgcount + (old.count if old else 0)
            infos[conn.topic] = TopicInfo(conn.topic, conn.msgtype, count)
        self.topic_infos = infos

    def messages(self, wanted: set[str] | None) -> Iterator[tuple[str, str, int, memoryview]]:
        conns = [c for c in self._reader.connections if wanted is None or c.topic in wanted]
        for conn, t_ns, raw in self._reader.messages(connections=conns):
            msg = self._ros1.deserialize_ros1(raw, conn.msgtype)
            ros2 = _to_ros2(msg, conn.msgtype, self._store)
            yield conn.topic, conn.msgtype, t_ns, self._store.serialize_cdr(ros2, conn.msgtype)

    def close(self) -> None:
        self._reader.close()


def _to_ros2(msg: Any, msgtype: str, store: Any) -> Any:
    """A ROS 2 message object of ``msgtype`` with the fields of ``msg`` (matched by name)."""
    from rosbags.typesys.base import Nodetype

    values = []
    for name, (kind, desc) in store.fielddefs[msgtype][1]:
        attr = name if hasattr(msg, name) else f'{name}_'
        if not hasattr(msg, attr):
            raise BagError(
                f'ROS 1 {msgtype} has no field {name!r} that ROS 2 {msgtype} needs: the two '
                'definitions differ; convert the bag with a migration that fills it'
            )
        value = getattr(msg, attr)
        if kind == Nodetype.NAME:
            value = _to_ros2(value, desc, store)
        elif kind in (Nodetype.ARRAY, Nodetype.SEQUENCE) and desc[0][0] == Nodetype.NAME:
            value = [_to_ros2(item, desc[0][1], store) for item in value]
        values.append(value)
    return store.types[msgtype](*values)
