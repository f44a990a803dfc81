"""The .msg texts of the event message types, for rosbags' typestore (no ROS import).

They are wire-compatible with upstream ROS 2 Jazzy: event_camera_msgs/msg/EventPacket
(ros-event-camera) and dvs_msgs/msg/Event, EventArray (the ROS 2 port of uzh-rpg/rpg_dvs_ros);
their RIHS01 type hashes equal upstream's (pinned in test/ros/test_msgs.py). The legacy
event_array_msgs/msg/EventArray (the package event_camera_msgs was renamed from; older drivers
and bags) has EventPacket's fields under its old name. The same texts are in msgs/*/msg/*.msg,
from which rosidl builds the rclpy packages where the system has none.
"""

from __future__ import annotations

from typing import Any

__all__ = [
    'DVS_EVENT_ARRAY_MSG',
    'DVS_EVENT_MSG',
    'EVENT_ARRAY_MSG',
    'EVENT_MESSAGE_TYPES',
    'EVENT_PACKET_MSG',
    'LEGACY_EVENT_ARRAY',
    'MSG_DEFINITIONS',
    'register_types',
    'typestore',
]

EVENT_PACKET_MSG = """\
std_msgs/Header header
uint32 height         # sensor height in pixels
uint32 width          # sensor width in pixels
uint64 seq            # sequence number, to detect lost messages
uint64 time_base      # event time = time_base + decoded event time
string encoding       # "evt3", "libcaer_cmp", "libcaer", "mono"
bool is_bigendian     # byte order of the events buffer
uint8[] events        # encoded events
"""

# ros-event-camera's msg_ros2/EventArray.msg: EventPacket's fields, the legacy type name
EVENT_ARRAY_MSG = EVENT_PACKET_MSG
LEGACY_EVENT_ARRAY = 'event_array_msgs/msg/EventArray'

DVS_EVENT_MSG = """\
uint16 x
uint16 y
builtin_interfaces/Time ts
bool polarity
"""

DVS_EVENT_ARRAY_MSG = """\
std_msgs/Header header
uint32 height
uint32 width
Event[] events
"""

# type name -> .msg text, in dependency order
MSG_DEFINITIONS = {
    'event_camera_msgs/msg/EventPacket': EVENT_PACKET_MSG,
    LEGACY_EVENT_ARRAY: EVENT_ARRAY_MSG,
    'dvs_msgs/msg/Event': DVS_EVENT_MSG,
    'dvs_msgs/msg/EventArray': DVS_EVENT_ARRAY_MSG,
}


# every event message type the decoders read, by ROS 2 type name
EVENT_MESSAGE_TYPES: tuple[str, ...] = (
    'event_camera_msgs/msg/EventPacket',
    LEGACY_EVENT_ARRAY,
    'dvs_msgs/msg/EventArray',
)


def register_types(store: Any) -> Any:
    """Add the event message types to a rosbags ``Typestore`` (ROS 2) and return it."""
    from rosbags.typesys import get_types_from_msg

    types: dict[str, Any] = {}
    for name, text in MSG_DEFINITIONS.items():
        types.update(get_types_from_msg(text, name))
    store.register(types)
    return store


def typestore() -> Any:
    """A rosbags typestore for ROS 2 Jazzy with the event message types registered."""
    from rosbags.typesys import Stores, get_typestore

    return register_types(get_typestore(Stores.ROS2_JAZZY))
