"""Message builders: times are exact, images carry their bytes, and the scaled camera info projects
a 3-D point onto the same place of the published image as the input camera info does on the input
image.
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip('sensor_msgs.msg')

from sensor_msgs.msg import CameraInfo

from deblursr_ros.images import luminance_to_fields
from deblursr_ros.ros_msgs import (
    StatusEntry,
    make_diagnostics,
    make_image,
    ns_to_time,
    scale_camera_info,
    serialize_image,
    time_to_ns,
)


@pytest.mark.parametrize(
    't_ns', [0, 1, 999_999_999, 1_744_227_144_744_040_812, -1, -1_500_000_000]
)
def test_time_conversion_is_exact_both_ways(t_ns: int) -> None:
    stamp = ns_to_time(t_ns)
    assert 0 <= stamp.nanosec < 1_000_000_000 and time_to_ns(stamp) == t_ns


def test_make_image_carries_fields_stamp_and_frame_id() -> None:
    frame = np.linspace(0, 1, 12, dtype=np.float32).reshape(3, 4)
    msg = make_image(luminance_to_fields(frame, 'mono16'), 5_000_000_123, 'davis')
    assert (msg.height, msg.width, msg.step, msg.encoding) == (3, 4, 8, 'mono16')
    assert time_to_ns(msg.header.stamp) == 5_000_000_123 and msg.header.frame_id == 'davis'
    np.testing.assert_array_equal(
        np.frombuffer(bytes(msg.data), '<u2').reshape(3, 4),
        np.rint(frame * 65535).astype(np.uint16),
    )


@pytest.mark.parametrize('encoding', ['mono8', 'mono16', '32FC1'])
@pytest.mark.parametrize(
    'frame_id', ['', 'a', 'ab', 'abc', 'davis', 'camera_0_optical_frame', 'é']
)
@pytest.mark.parametrize('stamp_ns', [0, 1_744_227_144_744_040_812, -1_500_000_000])
def test_a_serialized_image_is_the_message_rclpy_and_rosbags_read(
    encoding: str, frame_id: str, stamp_ns: int
) -> None:
    # every alignment the two strings leave (lengths 0-22, a 2-byte character) and odd widths
    from rclpy.serialization import deserialize_message, serialize_message
    from rosbags.typesys import Stores, get_typestore
    from sensor_msgs.msg import Image

    frame = np.random.default_rng(1).random((3, 5), dtype=np.float32)
    fields = luminance_to_fields(frame, encoding)
    expected = make_image(fields, stamp_ns, frame_id)
    raw = serialize_image(fields, stamp_ns, frame_id)
    assert deserialize_message(raw, Image) == expected
    # rclpy leaves its buffer's bytes in the padding: equal length, equal bytes elsewhere
    assert len(raw) == len(serialize_message(expected))
    read = get_typestore(Stores.ROS2_JAZZY).deserialize_cdr(raw, 'sensor_msgs/msg/Image')
    assert (read.header.frame_id, read.encoding, read.step) == (frame_id, encoding, fields.step)
    assert read.header.stamp.sec * 1_000_000_000 + read.header.stamp.nanosec == stamp_ns
    assert bytes(read.data) == fields.data


def project(k, point) -> np.ndarray:
    uvw = np.asarray(k, float).reshape(3, 3) @ point
    return uvw[:2] / uvw[2]


@pytest.mark.parametrize(
    'binning,roi,scale', [(0, None, 2), (2, None, 1), (2, (40, 20, 200, 120), 4)]
)
def test_scaled_camera_info_projects_points_onto_the_same_output_pixel(
    binning, roi, scale
) -> None:
    info = CameraInfo(
        width=346, height=260, distortion_model='plumb_bob', binning_x=binning, binning_y=binning
    )
    info.k = [250.0, 0.0, 172.3, 0.0, 251.0, 129.7, 0.0, 0.0, 1.0]
    info.p = [250.0, 0.0, 172.3, -25.0, 0.0, 251.0, 129.7, 0.0, 0.0, 0.0, 1.0, 0.0]
    info.d = [0.1, -0.2, 0.0, 0.0, 0.0]
    if roi is not None:
        info.roi.x_offset, info.roi.y_offset, info.roi.width, info.roi.height = roi
    out = scale_camera_info(info, scale, 42, 'davis')
    b = max(binning, 1)
    width, height = (roi[2], roi[3]) if roi else (346, 260)
    assert (out.width, out.height) == (width // b * scale, height // b * scale)
    assert (out.binning_x, out.binning_y, out.roi.width) == (0, 0, 0)
    assert list(out.d) == list(info.d) and time_to_ns(out.header.stamp) == 42
    point = np.array([0.3, -0.2, 1.7])
    u, v = project(info.k, point)  # full-sensor pixel
    off_x, off_y = (roi[0], roi[1]) if roi else (0, 0)
    expected = ((u - off_x + 0.5) / b * scale - 0.5, (v - off_y + 0.5) / b * scale - 0.5)
    np.testing.assert_allclose(project(out.k, point), expected, rtol=0, atol=1e-9)
    assert out.p[3] == pytest.approx(-25.0 * scale / b)


def test_diagnostics_carry_levels_names_and_formatted_values() -> None:
    msg = make_diagnostics(
        [
            StatusEntry('a', 'ok', 'fine', {'rate': 1.23456, 'n': 3}),
            StatusEntry('b', 'warn', 'events without frames'),
        ],
        ns_to_time(7),
        'deblur_node',
    )
    assert [(s.name, s.level, s.message) for s in msg.status] == [
        ('a', b'\x00', 'fine'),
        ('b', b'\x01', 'events without frames'),
    ]
    assert [(kv.key, kv.value) for kv in msg.status[0].values] == [('rate', '1.235'), ('n', '3')]
    assert msg.status[0].hardware_id == 'deblur_node'
