"""bagio: every bag kind opens through one API, including test_events_2 (empty storage id,
an embedded schema rosbags cannot parse), and what it reads deserializes and decodes."""

from __future__ import annotations

from pathlib import Path

import pytest
from recordings import needs, real

from deblursr_ros.bagio import BagError, open_bag
from deblursr_ros.msgdefs import typestore

PY = real('ros_event_camera_py')
needs_real = needs(PY)
EVENTS = {'/event_camera/events': 'event_camera_msgs/msg/EventPacket'}


@needs_real
@pytest.mark.parametrize(
    ('name', 'storage', 'count'),
    [
        ('test_events_1', 'sqlite3', 517),
        ('test_events_1/test_events_1.db3', 'sqlite3', 517),
        ('test_events_1.bag', 'ros1', 517),
        ('test_events_2', 'mcap', 100),
        ('test_events_2/test_events_2_0.mcap', 'mcap', 100),
    ],
)
def test_every_bag_kind_lists_topics_and_yields_deserializable_cdr(name, storage, count) -> None:
    with open_bag(PY / name) as bag:
        assert bag.storage == storage
        assert bag.topics() == EVENTS
        assert bag.topic_infos()['/event_camera/events'].count == count
        messages = list(bag.messages(topics=['/event_camera/events']))
        assert len(messages) == count
        times = [t for _, _, t, _ in messages]
        assert times == sorted(times)
        msg = bag.deserialize(messages[0][3], messages[0][1])
        assert msg.encoding in ('evt3', 'libcaer_cmp')


@needs_real
def test_the_broken_mcap_bag_keeps_its_recorded_best_effort_qos() -> None:
    with open_bag(PY / 'test_events_2') as bag:
        assert 'reliability: best_effort' in bag.topic_infos()['/event_camera/events'].offered_qos


@needs_real
def test_asking_for_an_unknown_topic_names_the_bag_topics() -> None:
    with (
        open_bag(PY / 'test_events_2') as bag,
        pytest.raises(
            BagError,
            match=r"topic\(s\) \['/nope'\] not in .*; its topics are \['/event_camera/events'\]",
        ),
    ):
        bag.messages(topics=['/nope'])


def test_a_missing_path_raises_bag_error(tmp_path) -> None:
    with pytest.raises(BagError, match=r'bag .*nothing does not exist'):
        open_bag(tmp_path / 'nothing')


def test_a_folder_without_bag_files_raises_bag_error(tmp_path) -> None:
    with pytest.raises(BagError, match=r'holds no single kind of bag file \(found none\)'):
        open_bag(tmp_path)


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_a_bag_written_by_rosbags_reads_back(tmp_path, storage) -> None:
    from rosbags.rosbag2 import StoragePlugin, Writer

    store = typestore()
    Packet = store.types['event_camera_msgs/msg/EventPacket']
    Header = store.types['std_msgs/msg/Header']
    Time = store.types['builtin_interfaces/msg/Time']
    import numpy as np

    msg = Packet(
        Header(Time(1, 2), 'cam'), 260, 346, 7, 123, 'mono', False, np.arange(16, dtype=np.uint8)
    )
    plugin = {'mcap': StoragePlugin.MCAP, 'sqlite3': StoragePlugin.SQLITE3}[storage]
    with Writer(tmp_path / 'bag', version=9, storage_plugin=plugin) as writer:
        conn = writer.add_connection('/ev', 'event_camera_msgs/msg/EventPacket', typestore=store)
        writer.write(conn, 42, store.serialize_cdr(msg, 'event_camera_msgs/msg/EventPacket'))
    with open_bag(tmp_path / 'bag') as bag:
        assert bag.topics() == {'/ev': 'event_camera_msgs/msg/EventPacket'}
        [(topic, msgtype, t_ns, raw)] = list(bag.messages())
        got = bag.deserialize(raw, msgtype)
    assert (topic, t_ns, got.seq, got.time_base, got.encoding) == ('/ev', 42, 7, 123, 'mono')
    assert got.events.tolist() == list(range(16))


def test_the_bag_writer_writes_what_the_reader_reads_and_names_its_errors(tmp_path: Path) -> None:
    from deblursr_ros.bagio import BagWriter

    with BagWriter(tmp_path / 'bag') as bag:
        bag.write('/exposure', 'std_msgs/msg/Int32', 5, bag.int32(7))
        bag.write(
            '/exposure',
            'std_msgs/msg/Int32',
            9,
            bag.typestore.serialize_cdr(bag.int32(8), 'std_msgs/msg/Int32'),
        )
        with pytest.raises(ValueError, match='topic /exposure carries std_msgs/msg/Int32, not'):
            bag.write('/exposure', 'std_msgs/msg/String', 10, b'')
        assert bag.counts == {'/exposure': 2}
    with open_bag(tmp_path / 'bag') as reader:
        got = [(t, reader.deserialize(raw, m).data) for _topic, m, t, raw in reader.messages()]
    assert got == [(5, 7), (9, 8)]
    with pytest.raises(FileExistsError, match='exists: rosbag2 writes a new folder'):
        BagWriter(tmp_path / 'bag')
    with pytest.raises(ValueError, match=r"bag storage must be one of \['mcap', 'sqlite3'\]"):
        BagWriter(tmp_path / 'other', storage='zip')
