"""Our event message definitions are wire-compatible with upstream Jazzy: same RIHS01 type
hashes, computed by rosbags from our .msg texts, by rosidl for the built rclpy packages, and
the msgs/ package files say the same as deblursr_ros.msgdefs."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from recordings import real, skip_reason

from deblursr_ros.msgdefs import MSG_DEFINITIONS, register_types, typestore

ROOT = Path(__file__).resolve().parents[2]
# upstream ros-event-camera/event_camera_msgs on Jazzy (the hash rosbag2 records for it)
EVENT_PACKET_HASH = 'RIHS01_d6fa176260b1f37e5a40845305315e150a0f18191241eb64f407442aa29844aa'
# upstream uzh-rpg/rpg_dvs_ros dvs_msgs, as its ROS 1 .msg texts (ROS 2 ports keep the fields)
UPSTREAM_DVS = {
    'dvs_msgs/msg/Event': 'uint16 x\nuint16 y\ntime ts\nbool polarity\n',
    'dvs_msgs/msg/EventArray': 'Header header\nuint32 height\nuint32 width\nEvent[] events\n',
}
UPSTREAM_DVS_HASHES = {
    'dvs_msgs/msg/Event': (
        'RIHS01_51cfc8e311acf01bf39b01e0e8f2fee8f9fa97e7979cf505c0610c8a8bc3fc3a'
    ),
    'dvs_msgs/msg/EventArray': (
        'RIHS01_0ea4aa5f4670adab1336550158b2e3c9bf60fe515a284c4215ed605bd559c995'
    ),
}


def test_event_packet_hash_equals_upstream_jazzy() -> None:
    assert typestore().hash_rihs01('event_camera_msgs/msg/EventPacket') == EVENT_PACKET_HASH


def test_the_real_bag_records_the_same_event_packet_hash() -> None:
    meta = real('ros_event_camera_py', 'test_events_1')
    if not meta.is_dir():
        pytest.skip(skip_reason(meta))
    assert EVENT_PACKET_HASH in (meta / 'metadata.yaml').read_text()


# ros-event-camera's msg_ros2/EventArray.msg (the event_array_msgs the package was renamed from):
# EventPacket's fields under the old name
UPSTREAM_EVENT_ARRAY = (
    'std_msgs/Header header\nuint32 height\nuint32 width\nuint64 seq\nuint64 time_base\n'
    'string encoding\nbool is_bigendian\nuint8[] events\n'
)
EVENT_ARRAY_HASH = 'RIHS01_4d9e7f80b4b36e539f2691dbbc8066ff7d58d64981df6cb2b04fd305ee436030'


def test_the_legacy_event_array_hash_is_that_of_the_upstream_definition() -> None:
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    name = 'event_array_msgs/msg/EventArray'
    upstream = get_typestore(Stores.ROS2_JAZZY)
    upstream.register(get_types_from_msg(UPSTREAM_EVENT_ARRAY, name))
    assert typestore().hash_rihs01(name) == upstream.hash_rihs01(name) == EVENT_ARRAY_HASH


def test_a_legacy_event_array_is_byte_for_byte_an_event_packet() -> None:
    import numpy as np

    store = typestore()
    header = store.types['std_msgs/msg/Header'](
        store.types['builtin_interfaces/msg/Time'](3, 4), 'f'
    )
    fields = (header, 2, 1, 5, 6, 'evt3', False, np.arange(4, dtype=np.uint8))
    packet = store.types['event_camera_msgs/msg/EventPacket'](*fields)
    legacy = store.types['event_array_msgs/msg/EventArray'](*fields)
    assert store.serialize_cdr(packet, 'event_camera_msgs/msg/EventPacket') == store.serialize_cdr(
        legacy, 'event_array_msgs/msg/EventArray'
    )


def test_dvs_hashes_equal_those_of_the_upstream_definitions() -> None:
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    upstream = get_typestore(Stores.ROS2_JAZZY)
    for name, text in UPSTREAM_DVS.items():
        upstream.register(get_types_from_msg(text, name))
    ours = typestore()
    for name, expected in UPSTREAM_DVS_HASHES.items():
        assert ours.hash_rihs01(name) == upstream.hash_rihs01(name) == expected


def test_register_types_adds_the_types_to_any_ros2_store() -> None:
    from rosbags.typesys import Stores, get_typestore

    store = register_types(get_typestore(Stores.ROS2_JAZZY))
    assert set(MSG_DEFINITIONS) <= set(store.types)


def test_a_message_round_trips_through_cdr() -> None:
    import numpy as np

    store = typestore()
    Packet = store.types['event_camera_msgs/msg/EventPacket']
    Header = store.types['std_msgs/msg/Header']
    Time = store.types['builtin_interfaces/msg/Time']
    msg = Packet(Header(Time(3, 4), 'f'), 2, 1, 5, 6, 'evt3', False, np.arange(4, dtype=np.uint8))
    raw = store.serialize_cdr(msg, 'event_camera_msgs/msg/EventPacket')
    back = store.deserialize_cdr(raw, 'event_camera_msgs/msg/EventPacket')
    assert (back.seq, back.time_base, back.encoding, back.events.tolist()) == (
        5,
        6,
        'evt3',
        [0, 1, 2, 3],
    )


@pytest.mark.parametrize('name', sorted(MSG_DEFINITIONS))
def test_msgs_package_files_define_the_same_types(name) -> None:
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    for other in MSG_DEFINITIONS:  # dependencies first (dvs EventArray needs Event)
        pkg, _, m = other.split('/')
        store.register(
            get_types_from_msg((ROOT / 'msgs' / pkg / 'msg' / f'{m}.msg').read_text(), other)
        )
    assert store.hash_rihs01(name) == typestore().hash_rihs01(name)


@pytest.mark.parametrize('name', sorted(MSG_DEFINITIONS))
def test_the_built_rclpy_packages_have_the_same_hashes(name) -> None:
    # rosidl writes the type description (with its RIHS01 hash) next to the built interface
    package, _, msg = name.split('/')
    pytest.importorskip(
        f'{package}.msg', reason=f'{package} is not built here (tools/build_msgs.sh)'
    )
    from ament_index_python.packages import PackageNotFoundError, get_package_share_directory

    try:
        share = Path(get_package_share_directory(package))
    except PackageNotFoundError:
        pytest.skip(f'{package} is importable but not in the ament index (AMENT_PREFIX_PATH)')
    description = json.loads((share / 'msg' / f'{msg}.json').read_text())
    hashes = {h['type_name']: h['hash_string'] for h in description['type_hashes']}
    assert hashes[name] == typestore().hash_rihs01(name)


@pytest.mark.ros
def test_rclpy_publishers_advertise_the_same_type_hashes() -> None:
    rclpy = pytest.importorskip('rclpy', reason='rclpy is not installed')
    event_msgs = pytest.importorskip('event_camera_msgs.msg', reason='event_camera_msgs not built')
    dvs = pytest.importorskip('dvs_msgs.msg', reason='dvs_msgs not built')
    from rclpy.context import Context

    ctx = Context()
    rclpy.init(context=ctx)
    try:
        node = rclpy.create_node('deblursr_hash_probe', context=ctx)
        types = {'/probe_events': event_msgs.EventPacket, '/probe_dvs': dvs.EventArray}
        for topic, cls in types.items():
            node.create_publisher(cls, topic, 1)
        for topic in types:
            [info] = node.get_publishers_info_by_topic(topic)
            assert str(info.topic_type_hash) == typestore().hash_rihs01(info.topic_type)
        node.destroy_node()
    finally:
        rclpy.shutdown(context=ctx)
