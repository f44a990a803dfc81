"""The node's parameters: one dataclass with ranges and choices, refused values say what is
allowed, and the ROS descriptors carry the same description and range.
"""

from __future__ import annotations

import pytest

from deblursr_ros.params import NodeParams, ParamError, param_specs, render_markdown_table


def test_the_issue_s_parameters_exist_with_their_defaults() -> None:
    p = NodeParams()
    assert (p.frames_per_exposure, p.output_rate_hz, p.stamp_position, p.model, p.device) == (
        14,
        0.0,
        'mid',
        'fast',
        'cpu',
    )
    names = {s.name for s in param_specs()}
    assert {
        'frames_per_exposure',
        'output_rate_hz',
        'exposure_us',
        'stamp_position',
        'output_encoding',
        'scale',
        'model',
        'device',
        'event_qos',
        'event_msg_type',
    } <= names


def test_every_parameter_has_a_description_and_numbers_have_a_range() -> None:
    for spec in param_specs():
        assert len(spec.description) > 10, spec.name
        if isinstance(spec.default, (int, float)) and not isinstance(spec.default, bool):
            assert spec.low is not None and spec.low <= spec.default <= spec.high, spec.name


def test_a_value_out_of_range_is_refused_with_the_range() -> None:
    with pytest.raises(ParamError, match=r"parameter 'scale' must be in \[1, 8\], got 0"):
        NodeParams(scale=0)


def test_a_value_outside_the_choices_is_refused_with_the_choices() -> None:
    with pytest.raises(
        ParamError,
        match=r"parameter 'stamp_position' must be one of mid, start, end, got 'middle'",
    ):
        NodeParams(stamp_position='middle')


def test_a_value_of_the_wrong_type_is_refused_but_an_int_for_a_double_is_fine() -> None:
    with pytest.raises(
        ParamError, match=r"parameter 'frames_per_exposure' must be a int, got '14' \(str\)"
    ):
        NodeParams(frames_per_exposure='14')
    assert NodeParams(output_rate_hz=200).output_rate_hz == 200.0


def test_an_unknown_parameter_name_is_an_error_naming_the_closest_one() -> None:
    with pytest.raises(
        ParamError,
        match=r"unknown parameter 'frames_per_exposre' \(did you mean 'frames_per_exposure'\?\)",
    ):
        NodeParams.from_mapping({'frames_per_exposre': 3})
    with pytest.raises(
        ParamError, match=r"unknown parameters 'modle' \(did you mean 'model'\?\), 'zzz':"
    ):
        NodeParams.from_mapping({'modle': 'default', 'zzz': 1})


def test_the_homography_takes_nine_numbers_integers_included_and_must_be_invertible() -> None:
    p = NodeParams(event_to_frame_homography=[2, 0, 10, 0, 2, 5, 0, 0, 1])
    assert p.event_to_frame_homography == (2.0, 0.0, 10.0, 0.0, 2.0, 5.0, 0.0, 0.0, 1.0)
    with pytest.raises(ParamError, match=r"'event_to_frame_homography' must be 9 finite numbers"):
        NodeParams(event_to_frame_homography=[1.0, 0.0, 0.0])
    with pytest.raises(ParamError, match=r'event_to_frame_homography: .* is singular'):
        NodeParams(event_to_frame_homography=[1, 2, 3, 2, 4, 6, 0, 0, 1])
    with pytest.raises(ParamError, match='must be 9 finite numbers'):
        NodeParams(event_to_frame_homography=[1.0, 0, 0, 0, float('nan'), 0, 0, 0, 1])


def test_the_table_has_a_row_per_parameter() -> None:
    rows = render_markdown_table().splitlines()[2:]
    assert [r.split('`')[1] for r in rows] == [s.name for s in param_specs()]


def test_ros_descriptors_carry_the_description_and_the_range() -> None:
    pytest.importorskip('rcl_interfaces.msg')
    from deblursr_ros.ros_msgs import parameter_descriptor

    specs = {s.name: s for s in param_specs()}
    scale = parameter_descriptor(specs['scale'])
    assert scale.description == specs['scale'].description and scale.read_only
    assert (scale.integer_range[0].from_value, scale.integer_range[0].to_value) == (1, 8)
    rate = parameter_descriptor(specs['output_rate_hz'])
    assert rate.floating_point_range[0].to_value == 100000.0
    assert (
        parameter_descriptor(specs['event_qos']).additional_constraints
        == 'one of: best_effort, reliable'
    )


def test_the_warm_up_size_is_hxw_or_empty() -> None:
    from deblursr_ros.params import parse_size

    assert NodeParams().warm_up_size == '' and parse_size('') is None
    assert parse_size(NodeParams.from_mapping({'warm_up_size': '260x346'}).warm_up_size) == (
        260,
        346,
    )
    for bad in ('346', '260x', 'x346', '0x346', '260x346x2', '-1x5', 'axb', '9000x10'):
        with pytest.raises(ParamError, match="warm_up_size must be 'HxW'"):
            NodeParams.from_mapping({'warm_up_size': bad})
