"""Image conversions: every input encoding gives the same luminance, outputs round-trip, bad data
is refused.
"""

from __future__ import annotations

from types import SimpleNamespace

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from deblursr_ros.images import (
    INPUT_ENCODINGS,
    ImageError,
    image_to_luminance,
    luminance_stack_to_fields,
    luminance_to_fields,
)


def make_msg(pixels: np.ndarray, encoding: str, *, pad: int = 0, bigendian: bool = False):
    """An Image-like object; rows padded with `pad` garbage bytes."""
    height, width = pixels.shape[:2]
    if bigendian:
        pixels = pixels.astype(pixels.dtype.newbyteorder('>'))
    rows = pixels.reshape(height, -1).view(np.uint8).reshape(height, -1)
    padded = np.concatenate([rows, np.full((height, pad), 0xAB, np.uint8)], axis=1)
    return SimpleNamespace(
        height=height,
        width=width,
        encoding=encoding,
        is_bigendian=int(bigendian),
        step=padded.shape[1],
        data=padded.tobytes(),
    )


@pytest.fixture
def gray8() -> np.ndarray:
    return np.random.default_rng(0).integers(0, 256, (7, 11), dtype=np.uint8)


def test_mono8_and_8uc1_scale_to_unit_range(gray8: np.ndarray) -> None:
    for encoding in ('mono8', '8UC1'):
        lum = image_to_luminance(make_msg(gray8, encoding))
        assert lum.dtype == np.float32 and lum.shape == (7, 11)
        np.testing.assert_allclose(lum, gray8 / 255.0, atol=1e-7)


def test_mono16_is_read_in_either_byte_order() -> None:
    gray16 = np.random.default_rng(1).integers(0, 65536, (5, 9), dtype=np.uint16)
    little = image_to_luminance(make_msg(gray16, 'mono16'))
    big = image_to_luminance(make_msg(gray16, 'mono16', bigendian=True))
    np.testing.assert_allclose(little, gray16 / 65535.0, atol=1e-7)
    np.testing.assert_array_equal(little, big)


def test_row_padding_in_step_is_ignored(gray8: np.ndarray) -> None:
    np.testing.assert_array_equal(
        image_to_luminance(make_msg(gray8, 'mono8', pad=5)),
        image_to_luminance(make_msg(gray8, 'mono8')),
    )


def test_colour_is_reduced_like_opencv_rgb2gray() -> None:
    rgb = np.random.default_rng(2).integers(0, 256, (6, 8, 3), dtype=np.uint8)
    lum_rgb = image_to_luminance(make_msg(rgb, 'rgb8', pad=3))
    lum_bgr = image_to_luminance(make_msg(rgb[..., ::-1].copy(), 'bgr8'))
    np.testing.assert_allclose(lum_rgb, lum_bgr, atol=1e-6)
    # OpenCV rounds to uint8: agree to half a grey level.
    np.testing.assert_allclose(
        lum_rgb, cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY) / 255.0, atol=0.5 / 255 + 1e-6
    )


def test_a_grey_colour_pixel_keeps_its_value() -> None:
    grey = np.full((2, 3, 3), 128, np.uint8)
    np.testing.assert_allclose(image_to_luminance(make_msg(grey, 'rgb8')), 128 / 255.0, atol=1e-6)


@settings(max_examples=40, deadline=None)
@given(arrays(np.uint8, st.tuples(st.integers(1, 12), st.integers(1, 12))))
def test_mono8_round_trips_exactly(pixels: np.ndarray) -> None:
    fields = luminance_to_fields(image_to_luminance(make_msg(pixels, 'mono8')), 'mono8')
    assert (fields.height, fields.width, fields.step) == (
        pixels.shape[0],
        pixels.shape[1],
        pixels.shape[1],
    )
    assert fields.data == pixels.tobytes()


@settings(max_examples=40, deadline=None)
@given(arrays(np.uint16, st.tuples(st.integers(1, 8), st.integers(1, 8))))
def test_mono16_round_trips_exactly(pixels: np.ndarray) -> None:
    fields = luminance_to_fields(image_to_luminance(make_msg(pixels, 'mono16')), 'mono16')
    assert fields.step == 2 * pixels.shape[1] and fields.is_bigendian == 0
    np.testing.assert_array_equal(np.frombuffer(fields.data, '<u2').reshape(pixels.shape), pixels)


def test_output_32fc1_keeps_floats_and_clips_out_of_range() -> None:
    image = np.array([[0.25, -0.5], [1.5, np.nan]], np.float32)
    fields = luminance_to_fields(image, '32FC1')
    np.testing.assert_array_equal(
        np.frombuffer(fields.data, '<f4').reshape(2, 2), [[0.25, 0.0], [1.0, 0.0]]
    )
    back = image_to_luminance(SimpleNamespace(**vars(fields)))
    np.testing.assert_array_equal(back, [[0.25, 0.0], [1.0, 0.0]])


def test_output_mono8_rounds_to_the_nearest_level() -> None:
    fields = luminance_to_fields(
        np.array([[0.0, 0.5 / 255 - 1e-4, 0.5 / 255 + 1e-4, 1.0]]), 'mono8'
    )
    assert list(fields.data) == [0, 0, 1, 255]


@pytest.mark.parametrize('encoding', ['mono8', 'mono16', '32FC1'])
def test_a_stack_converts_as_each_of_its_frames_does(encoding: str) -> None:
    rng = np.random.default_rng(3)
    frames = rng.uniform(-0.2, 1.2, (4, 5, 7)).astype(np.float32)
    frames[0, 0, 0], frames[2, 1, 3], frames[3, 4, 6] = np.nan, np.inf, -np.inf
    stack = luminance_stack_to_fields(frames, encoding)
    assert [f.data for f in stack] == [luminance_to_fields(f, encoding).data for f in frames]
    assert {(f.height, f.width, f.encoding) for f in stack} == {(5, 7, encoding)}
    first = np.frombuffer(stack[0].data, _OUT_DTYPES[encoding]).reshape(5, 7)
    assert first[0, 0] == 0  # NaN -> 0
    assert np.frombuffer(stack[2].data, _OUT_DTYPES[encoding]).reshape(5, 7)[1, 3] == (
        1.0 if encoding == '32FC1' else np.iinfo(_OUT_DTYPES[encoding]).max
    )


_OUT_DTYPES = {'mono8': np.uint8, 'mono16': np.dtype('<u2'), '32FC1': np.dtype('<f4')}


def test_a_stack_of_the_wrong_shape_is_refused() -> None:
    with pytest.raises(ImageError, match=r'expected a non-empty \(N, H, W\) stack'):
        luminance_stack_to_fields(np.zeros((3, 3)), 'mono8')


def test_every_input_encoding_is_accepted() -> None:
    assert set(INPUT_ENCODINGS) >= {'mono8', 'mono16', '8UC1', 'rgb8', 'bgr8'}


def test_unknown_encoding_is_refused_with_the_supported_list(gray8: np.ndarray) -> None:
    with pytest.raises(
        ImageError, match=r"unsupported image encoding 'yuv422': expected one of mono8"
    ):
        image_to_luminance(make_msg(gray8, 'yuv422'))


def test_truncated_data_is_refused(gray8: np.ndarray) -> None:
    msg = make_msg(gray8, 'mono8')
    msg.data = msg.data[:-1]
    with pytest.raises(
        ImageError, match=r'image data has 76 bytes, expected at least 77 .* truncated'
    ):
        image_to_luminance(msg)


def test_a_step_shorter_than_a_row_is_refused(gray8: np.ndarray) -> None:
    msg = make_msg(gray8, 'mono8')
    msg.step = 10
    with pytest.raises(
        ImageError, match=r'image step 10 is shorter than a row of 11 mono8 pixels'
    ):
        image_to_luminance(msg)


def test_an_empty_image_is_refused() -> None:
    msg = SimpleNamespace(height=0, width=4, encoding='mono8', is_bigendian=0, step=4, data=b'')
    with pytest.raises(
        ImageError, match=r'image of size 4x0 \(mono8\): expected a non-empty image'
    ):
        image_to_luminance(msg)


def test_nan_pixels_in_a_float_image_are_refused() -> None:
    pixels = np.array([[0.1, np.nan, np.inf]], np.float32)
    with pytest.raises(ImageError, match=r'32FC1 image has 2 non-finite pixels'):
        image_to_luminance(make_msg(pixels, '32FC1'))


def test_unknown_output_encoding_is_refused() -> None:
    with pytest.raises(
        ImageError, match=r"unsupported output encoding 'rgb8': expected one of mono8, mono16"
    ):
        luminance_to_fields(np.zeros((2, 2)), 'rgb8')


def test_an_rclpy_image_message_converts_the_same_as_a_plain_object(gray8: np.ndarray) -> None:
    sensor_msgs = pytest.importorskip('sensor_msgs.msg')
    plain = make_msg(gray8, 'mono8', pad=1)
    msg = sensor_msgs.Image(
        height=plain.height, width=plain.width, encoding='mono8', is_bigendian=0, step=plain.step
    )
    msg.data = plain.data
    np.testing.assert_array_equal(image_to_luminance(msg), image_to_luminance(plain))


@pytest.mark.parametrize('encoding', ['mono8', 'mono16', '32FC1'])
def test_the_compiled_conversion_is_byte_equal_to_numpys(encoding: str) -> None:
    from deblursr_ros import images

    if images._quantize_compiled is None:
        pytest.skip('numba is not installed')
    rng = np.random.default_rng(5)
    frames = rng.uniform(-0.2, 1.2, (3, 40, 64)).astype(np.float32)
    # values that land on a half level after scaling (ties go to the even level), and the
    # non-finite ones
    levels = np.arange(0, 255, dtype=np.float32)
    halves = ((levels + np.float32(0.5)) / np.float32(255))[::5]
    frames[0, 0, : halves.size] = halves
    frames[1, 0, :3] = np.nan, np.inf, -np.inf
    dtype_str, full_scale = images._OUTPUT[encoding]
    compiled = images._quantize(frames, dtype_str, full_scale)
    expected = images._quantize_numpy(frames, dtype_str, full_scale)
    assert compiled.dtype == expected.dtype
    assert compiled.tobytes() == expected.tobytes()
    # float64 input: converted to float32 first, as the numpy path does
    assert images._quantize(frames.astype(np.float64), dtype_str, full_scale).tobytes() == (
        expected.tobytes()
    )
