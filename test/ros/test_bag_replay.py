"""bag_replay's loop without ROS: pacing, topic choice, and the step protocol, with a fake
middleware."""

from __future__ import annotations

import threading

import pytest

from deblursr_ros.tools.bag_replay import (
    BagMessage,
    Pacer,
    PassPeriod,
    ReplayOptions,
    parse_remap,
    pick_frame_topic,
    replay,
)

FRAMES = '/cam/image_raw'
EVENTS = '/cam/events'
MS = 1_000_000


class FakeClock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def _bag() -> list[BagMessage]:
    # events, frame, events, frame, events (record times in ms)
    return [
        BagMessage(EVENTS, 'event_camera_msgs/msg/EventPacket', 0 * MS, b'e0'),
        BagMessage(FRAMES, 'sensor_msgs/msg/Image', 10 * MS, b'f0'),
        BagMessage(EVENTS, 'event_camera_msgs/msg/EventPacket', 20 * MS, b'e1'),
        BagMessage(FRAMES, 'sensor_msgs/msg/Image', 30 * MS, b'f1'),
        BagMessage(EVENTS, 'event_camera_msgs/msg/EventPacket', 40 * MS, b'e2'),
    ]


def test_pacer_waits_the_recorded_gaps_divided_by_the_rate() -> None:
    clock = FakeClock()
    pacer = Pacer(2.0, now=clock)
    assert pacer.delay_s(5_000_000_000) == 0.0  # the first message sets the origin
    assert pacer.delay_s(7_000_000_000) == pytest.approx(1.0)
    clock.now += 0.25
    assert pacer.delay_s(7_000_000_000) == pytest.approx(0.75)
    assert Pacer(0.0, now=clock).delay_s(9_000_000_000) == 0.0


def test_a_looped_pass_stands_for_its_frames_span_and_one_frame_period() -> None:
    frames_only = PassPeriod()
    for message in _bag():
        frames_only.add(message)
    assert frames_only.period_ns() == 40 * MS  # frames at 10 and 30 ms: 2 frames, 2 periods
    events_only = PassPeriod()
    for message in _bag():
        if message.topic == EVENTS:
            events_only.add(message)
    assert events_only.period_ns() == 60 * MS  # 3 messages 20 ms apart
    assert PassPeriod().period_ns() == 0


def test_the_next_pass_keeps_the_frame_rate_on_the_same_clock() -> None:
    clock = FakeClock()
    pacer = Pacer(2.0, now=clock)
    assert pacer.delay_s(0) == 0.0
    clock.now += 0.015  # the pass published its last frame (30 ms at 2x) late
    pacer.next_pass(40 * MS)
    # the second pass's first frame (10 ms) is due 25 ms after the first pass began: one
    # frame period (20 ms of record time) after its last frame, late or not
    assert pacer.delay_s(10 * MS) == pytest.approx(0.025 - 0.015)
    pacer.next_pass(0)  # nothing to go by: the next pass starts when it is reached
    assert pacer.delay_s(10 * MS) == 0.0


def test_pacer_refuses_a_negative_rate() -> None:
    with pytest.raises(ValueError, match=r'rate must be >= 0 \(0 = as fast as possible\), got -1'):
        Pacer(-1.0)


def test_remap_is_written_from_colon_equals_to() -> None:
    assert parse_remap('/dvs/events:=/deblur_node/events') == (
        '/dvs/events',
        '/deblur_node/events',
    )
    with pytest.raises(ValueError, match="a remap is written FROM:=TO, got '/a=/b'"):
        parse_remap('/a=/b')


def test_frame_topic_is_the_only_image_topic_that_is_not_ground_truth() -> None:
    topics = {
        FRAMES: 'sensor_msgs/msg/Image',
        '/cam/ground_truth/image_raw': 'sensor_msgs/msg/Image',
        EVENTS: 'event_camera_msgs/msg/EventPacket',
    }
    assert pick_frame_topic(topics, None) == FRAMES
    with pytest.raises(
        ValueError, match=r"Image topics \['/a', '/b'\]: name it with --step-frame-topic"
    ):
        pick_frame_topic({'/a': 'sensor_msgs/msg/Image', '/b': 'sensor_msgs/msg/Image'}, None)
    with pytest.raises(ValueError, match='--step-frame-topic /x is not in the bag'):
        pick_frame_topic(topics, '/x')


def _run(options: ReplayOptions, node: object | None = None, stop: threading.Event | None = None):
    """Replays _bag(); the fake node answers `answer_per_frame` times whenever the replay waits."""
    published: list[bytes] = []
    answers = [0]
    frames_seen = [0]
    stop = stop or threading.Event()

    def publish(message: BagMessage) -> None:
        published.append(message.raw)
        if message.topic == FRAMES:
            frames_seen[0] += 1

    def wait(_seconds: float) -> None:
        # The node answers a frame only once it has seen the events after it (pipelined step mode).
        if node == 'answers' and published and published[-1].startswith(b'e') and frames_seen[0]:
            answers[0] = frames_seen[0] * options.step_count

    stats = replay(lambda: iter(_bag()), publish, options, stop, wait, lambda: answers[0], FRAMES)
    return published, stats


def test_replay_publishes_every_message_in_record_order() -> None:
    published, stats = _run(ReplayOptions(rate=0))
    assert published == [b'e0', b'f0', b'e1', b'f1', b'e2']
    assert (stats.published, stats.frames, stats.stopped) == (5, 2, False)


def test_loop_replays_the_bag_until_stopped() -> None:
    stop = threading.Event()
    count = [0]

    def publish(_message: BagMessage) -> None:
        count[0] += 1
        if count[0] == 12:
            stop.set()

    stats = replay(
        lambda: iter(_bag()),
        publish,
        ReplayOptions(rate=0, loop=True),
        stop,
        lambda _s: None,
        lambda: 0,
        FRAMES,
    )
    assert count[0] == 12  # two passes and two messages of the third
    assert stats.stopped


def test_step_mode_holds_each_frame_until_the_previous_frames_are_answered() -> None:
    published, stats = _run(
        ReplayOptions(step=True, step_count=3, step_timeout_s=2.0), node='answers'
    )
    assert published == [b'e0', b'f0', b'e1', b'f1', b'e2']
    assert stats.answers == 6
    assert stats.step_timeouts == 0


def test_step_mode_goes_on_after_the_timeout_when_the_node_is_silent() -> None:
    published, stats = _run(ReplayOptions(step=True, step_count=2, step_timeout_s=0.05), node=None)
    assert published == [b'e0', b'f0', b'e1', b'f1', b'e2']
    assert stats.step_timeouts == 2  # before the second frame and at the end of the bag


def test_a_stop_request_ends_the_replay_before_the_next_message() -> None:
    stop = threading.Event()
    sent: list[bytes] = []

    def publish(message: BagMessage) -> None:
        sent.append(message.raw)
        stop.set()

    stats = replay(
        lambda: iter(_bag()),
        publish,
        ReplayOptions(rate=1.0),
        stop,
        lambda _s: None,
        lambda: 0,
        FRAMES,
    )
    assert sent == [b'e0']
    assert stats.stopped


def test_a_frame_the_node_drops_costs_one_step_timeout_only() -> None:
    bag = [
        BagMessage(FRAMES if i % 2 else EVENTS, 'x', i * MS, b'f' if i % 2 else b'e')
        for i in range(8)
    ]
    answers = [0]
    frames = [0]

    def publish(message: BagMessage) -> None:
        frames[0] += message.topic == FRAMES

    def wait(_seconds: float) -> None:
        # The node drops the first frame (no events in its exposure) and answers every later one
        # twice.
        answers[0] = 2 * max(frames[0] - 1, 0)

    stats = replay(
        lambda: iter(bag),
        publish,
        ReplayOptions(step=True, step_count=2, step_timeout_s=0.2),
        threading.Event(),
        wait,
        lambda: answers[0],
        FRAMES,
    )
    assert (stats.frames, stats.answers, stats.step_timeouts) == (4, 6, 1)


def test_a_message_type_this_environment_lacks_names_the_type_and_the_fix() -> None:
    from deblursr_ros.tools.bag_replay import message_class

    assert message_class('std_msgs/msg/Int32').__name__ == 'Int32'
    with pytest.raises(
        ValueError,
        match=r'the bag has messages of type acme_msgs/msg/Thing, which this '
        r'ROS environment lacks .* or leave the topic out with --topics',
    ):
        message_class('acme_msgs/msg/Thing')
