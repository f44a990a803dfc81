"""bag_replay: plays a recorded bag (rosbag2 sqlite3 or MCAP, or ROS 1) into a live ROS graph.

The recorded serialized bytes are published as they are (`Publisher.publish(bytes)`), so nothing is
decoded on the way. Timing: the original (`--rate 1`), faster or slower (`--rate 4`), as fast as
possible (`--rate 0`), or `--step`, which waits for the node's answers to every frame:
deterministic replays for offline tests. `--clock` publishes /clock (the bag's record time) for
nodes with `use_sim_time`.

Step mode is pipelined by one frame: after frame k is published, the messages recorded after it
still flow (the node may need events recorded after the frame to know its exposure is complete),
and frame k + 1 is held until the node has published `--step-count` answers since frame k went out,
or `--step-timeout` has passed (a frame the node drops costs one timeout). At the end of the bag,
the replay waits for the last frame's answers the same way.

`--loop` starts the bag again one frame period after its last frame (`PassPeriod`; without frames
one mean message gap after its last message), so a looped camera keeps its frame rate; a bag of up to
`LOOP_CACHE_BYTES` on disk is read once.
"""

from __future__ import annotations

import argparse
import gc
import importlib
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType

__all__ = [
    'BagMessage',
    'Pacer',
    'ReplayOptions',
    'ReplayStats',
    'main',
    'parse_remap',
    'publish_classes',
    'read_bag',
    'replay',
]

IMAGE_TYPE = 'sensor_msgs/msg/Image'
CLOCK_TOPIC = '/clock'
LEGACY_EVENT_ARRAY = 'event_array_msgs/msg/EventArray'
EVENT_PACKET = 'event_camera_msgs/msg/EventPacket'


@dataclass(frozen=True)
class BagMessage:
    topic: str
    msgtype: str
    t_ns: int  # record time
    raw: bytes  # CDR


@dataclass(frozen=True)
class ReplayOptions:
    rate: float = 1.0  # 1 = recorded timing, 0 = as fast as possible
    loop: bool = False
    clock: bool = (
        False  # publish /clock (rosgraph_msgs/Clock) with the record time of each message
    )
    topics: frozenset[str] | None = None  # None = every topic in the bag
    remap: dict[str, str] = field(default_factory=dict)  # bag topic -> published topic
    step: bool = False
    step_frame_topic: str | None = (
        None  # bag topic of the frames; None = the bag's only raw Image topic
    )
    step_answer_topic: str = '/deblur_node/sharp/image_raw'
    step_count: int = 1  # answers per frame (the node's frames_per_exposure)
    step_timeout_s: float = 10.0
    wait_for_subscribers_s: float = (
        5.0  # before the first message: wait until the frames are subscribed
    )
    qos_depth: int = 1000
    as_event_packet: bool = False  # publish legacy event_array_msgs/EventArray as EventPacket


@dataclass
class ReplayStats:
    published: int = 0
    frames: int = 0
    answers: int = 0
    step_timeouts: int = 0
    stopped: bool = False
    first_publish_s: float | None = None  # time.monotonic() of the first and the last publish
    last_publish_s: float | None = None

    @property
    def publish_span_s(self) -> float:
        """Seconds from the first message published to the last (0 for fewer than two)."""
        if self.first_publish_s is None or self.last_publish_s is None:
            return 0.0
        return self.last_publish_s - self.first_publish_s


def parse_remap(spec: str) -> tuple[str, str]:
    """'/from:=/to' -> ('/from', '/to')."""
    source, sep, target = spec.partition(':=')
    if not sep or not source or not target:
        raise ValueError(
            f'a remap is written FROM:=TO, got {spec!r}: e.g. /dvs/events:=/deblur_node/events'
        )
    return source, target


class Pacer:
    """Maps record times to wall-clock deadlines at `rate` times the recorded speed (rate 0: no
    waiting)."""

    def __init__(self, rate: float, now: Callable[[], float] = time.monotonic) -> None:
        if rate < 0:
            raise ValueError(f'rate must be >= 0 (0 = as fast as possible), got {rate}')
        self.rate = rate
        self._now = now
        self._origin: tuple[int, float] | None = None

    def delay_s(self, t_ns: int) -> float:
        """Seconds to wait before publishing a message recorded at `t_ns` (<= 0: publish now)."""
        if self.rate == 0:
            return 0.0
        if self._origin is None:
            self._origin = (t_ns, self._now())
        t0_ns, wall0 = self._origin
        return (t_ns - t0_ns) * 1e-9 / self.rate - (self._now() - wall0)

    def restart(self) -> None:
        self._origin = None

    def next_pass(self, period_ns: int) -> None:
        """The bag starts again ``period_ns`` of record time after the last pass started: its
        messages keep their deadlines on the same clock (a pass that ran late is caught up)."""
        if self._origin is None or self.rate == 0 or period_ns <= 0:
            self._origin = None
            return
        t0_ns, wall0 = self._origin
        self._origin = (t0_ns, wall0 + period_ns * 1e-9 / self.rate)


class PassPeriod:
    """How much record time one pass of a looped bag stands for: its frames' (the first Image
    topic's) span and one frame period, so a camera's frame rate goes on across the loop; without
    two frames, its messages' span and one mean gap."""

    def __init__(self) -> None:
        self.first_ns: int | None = None
        self.last_ns = 0
        self.count = 0
        self.frame_topic: str | None = None
        self.frames: list[int] = []

    def add(self, message: BagMessage) -> None:
        if self.first_ns is None:
            self.first_ns = message.t_ns
        self.last_ns = message.t_ns
        self.count += 1
        if self.frame_topic is None and message.msgtype == IMAGE_TYPE:
            self.frame_topic = message.topic
        if message.topic == self.frame_topic:
            self.frames.append(message.t_ns)

    def period_ns(self) -> int:
        if len(self.frames) >= 2:
            n = len(self.frames)
            return round((self.frames[-1] - self.frames[0]) * n / (n - 1))
        if self.first_ns is None or self.count < 2:
            return 0
        return round((self.last_ns - self.first_ns) * self.count / (self.count - 1))


LOOP_CACHE_BYTES = 256 * 2**20  # a looped bag up to this size on disk is read once


def bag_bytes(path: str) -> int:
    """The bytes of a bag on disk: its file, or every file of its folder."""
    bag = Path(path)
    if bag.is_dir():
        return sum(f.stat().st_size for f in bag.rglob('*') if f.is_file())
    return bag.stat().st_size if bag.exists() else 0


def read_bag(path: str) -> tuple[dict[str, str], Iterator[BagMessage]]:
    """(topic -> msgtype, messages in record order) through deblursr_ros.bagio (sqlite3, MCAP, ROS
    1 as CDR, and bags like test_events_2 with an empty storage id and an unparsable embedded
    schema)."""
    from deblursr_ros.bagio import open_bag

    bag = open_bag(path)
    topics = bag.topics()

    def messages() -> Iterator[BagMessage]:
        try:
            for topic, msgtype, t_ns, raw in bag.messages():
                yield BagMessage(topic, msgtype, int(t_ns), bytes(raw))
        finally:
            bag.close()

    return topics, messages()


def pick_frame_topic(topics: dict[str, str], requested: str | None) -> str:
    """The bag topic whose Images step mode waits on: `requested`, or the only Image topic that is
    not ground truth."""
    if requested is not None:
        if requested not in topics:
            raise ValueError(
                f'--step-frame-topic {requested} is not in the bag; '
                f'its topics are {sorted(topics)}'
            )
        return requested
    images = [t for t, m in topics.items() if m == IMAGE_TYPE and 'ground_truth' not in t]
    if len(images) != 1:
        raise ValueError(
            f'step mode needs one frame topic, the bag has Image topics {sorted(images)}: '
            'name it with --step-frame-topic'
        )
    return images[0]


def message_class(msgtype: str) -> type:
    """'sensor_msgs/msg/Image' -> the rclpy message class."""
    package, _, name = msgtype.split('/')
    try:
        return getattr(importlib.import_module(f'{package}.msg'), name)
    except (ImportError, AttributeError) as error:
        raise ValueError(
            f'the bag has messages of type {msgtype}, which this ROS environment lacks ({error}): '
            'install or build the message package (tools/setup_env.sh builds '
            'event_camera_msgs, dvs_msgs and event_array_msgs), or leave the topic out with '
            '--topics'
        ) from None


def publish_classes(
    topics: dict[str, str], as_event_packet: bool, log: Callable[[str], None] = print
) -> dict[str, type]:
    """The rclpy class each topic is published with. The legacy event_array_msgs/EventArray has
    EventPacket's fields, so its recorded bytes are valid EventPackets: it goes out as
    event_camera_msgs/EventPacket when asked (``as_event_packet``) or where event_array_msgs is
    not installed, which deblur_node reads with its default event_msg_type."""
    classes = {}
    for topic, msgtype in topics.items():
        if msgtype == LEGACY_EVENT_ARRAY and not as_event_packet:
            try:
                classes[topic] = message_class(msgtype)
                continue
            except ValueError:
                log(
                    f'{topic}: {msgtype} is not installed here: publishing it as {EVENT_PACKET} '
                    '(the same fields)'
                )
        classes[topic] = message_class(EVENT_PACKET if msgtype == LEGACY_EVENT_ARRAY else msgtype)
    return classes


def replay(
    messages: Callable[[], Iterable[BagMessage]],
    publish: Callable[[BagMessage], None],
    options: ReplayOptions,
    stop: threading.Event,
    wait: Callable[[float], None],
    answers: Callable[[], int],
    frame_topic: str | None,
    log: Callable[[str], None] = lambda _text: None,
) -> ReplayStats:
    """The replay loop without ROS: publish in record order at the options' pace; in step mode hold
    each frame until `answers()` reaches step_count per earlier frame. `wait(s)` sleeps up to s
    seconds while the middleware runs (it returns early when `stop` is set); returns when the bag
    ends or `stop` is set."""
    stats = ReplayStats()
    pacer = Pacer(0.0 if options.step else options.rate)

    baseline = [0]  # answers counted when the last frame was published
    waiting = [False]  # a published frame has not been answered (or timed out) yet

    def wait_for_answers() -> None:
        """Until the node has published step_count answers since the last frame went out. A frame
        the node drops (no events in its exposure, say) costs one timeout, not one per later frame.
        """
        if not waiting[0]:
            return
        waiting[0] = False
        deadline = time.monotonic() + options.step_timeout_s
        while not stop.is_set() and answers() - baseline[0] < options.step_count:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                stats.step_timeouts += 1
                log(
                    f'step: {answers() - baseline[0]} answers to frame {stats.frames}, expected '
                    f'{options.step_count}; going on after {options.step_timeout_s} s'
                )
                return
            wait(min(remaining, 0.05))

    while not stop.is_set():
        span = PassPeriod()
        for message in messages():
            if stop.is_set():
                break
            span.add(message)
            if options.step and message.topic == frame_topic:
                wait_for_answers()
            delay = pacer.delay_s(message.t_ns)
            while delay > 0 and not stop.is_set():
                wait(min(delay, 0.05))
                delay = pacer.delay_s(message.t_ns)
            if stop.is_set():
                break
            if message.topic == frame_topic:
                baseline[0] = answers()
                waiting[0] = options.step
            publish(message)
            stats.last_publish_s = time.monotonic()
            if stats.first_publish_s is None:
                stats.first_publish_s = stats.last_publish_s
            stats.published += 1
            if message.topic == frame_topic:
                stats.frames += 1
        if options.step and not stop.is_set():
            wait_for_answers()
        if not options.loop:
            break
        # Started again at once, a pass of bags/davis346_cars (4 frames at 25 Hz in 174 ms of
        # events) gave 23 frames/s at 1x; reopening the bag between passes had given 20.
        pacer.next_pass(span.period_ns())
    stats.answers = answers()
    stats.stopped = stop.is_set()
    return stats


def _split_ros_args(argv: Sequence[str]) -> tuple[list[str], list[str]]:
    """Our arguments, and everything from `--ros-args` on (for rclpy: remaps, parameters, log
    levels)."""
    argv = list(argv)
    if '--ros-args' in argv:
        i = argv.index('--ros-args')
        return argv[:i], argv[i:]
    return argv, []


def _parse_args(argv: Sequence[str]) -> argparse.Namespace:
    ours, ros_args = _split_ros_args(argv)
    parser = argparse.ArgumentParser(prog='bag_replay', description=__doc__.split('\n\n')[0])
    parser.add_argument('bag', help='rosbag2 folder, .mcap, .db3 or ROS 1 .bag')
    parser.add_argument(
        '--rate',
        type=float,
        default=1.0,
        help='speed factor of the recorded timing; 0 = as fast as possible (default 1)',
    )
    parser.add_argument(
        '--loop',
        action='store_true',
        help='start again at the end of the bag, one frame period after its last frame',
    )
    parser.add_argument('--clock', action='store_true', help='publish /clock for use_sim_time')
    parser.add_argument(
        '--topics', nargs='+', metavar='TOPIC', help='replay only these bag topics'
    )
    parser.add_argument(
        '--remap',
        action='append',
        default=[],
        metavar='FROM:=TO',
        help='publish bag topic FROM on TO (repeatable)',
    )
    parser.add_argument(
        '--step',
        action='store_true',
        help='hold each frame until the node has answered the previous ones',
    )
    parser.add_argument(
        '--step-frame-topic', help='bag topic of the frames (default: the only Image topic)'
    )
    parser.add_argument(
        '--step-answer-topic',
        default='/deblur_node/sharp/image_raw',
        help="topic of the node's answers (default /deblur_node/sharp/image_raw)",
    )
    parser.add_argument(
        '--step-count',
        type=int,
        default=1,
        help="answers per frame: the node's frames_per_exposure (default 1)",
    )
    parser.add_argument(
        '--step-timeout',
        type=float,
        default=10.0,
        help='seconds to wait for the answers to a frame (default 10)',
    )
    parser.add_argument(
        '--wait-for-subscribers',
        type=float,
        default=5.0,
        help='seconds to wait until the replayed topics are subscribed (default 5)',
    )
    parser.add_argument(
        '--qos-depth', type=int, default=1000, help='publisher queue depth (default 1000)'
    )
    parser.add_argument(
        '--as-event-packet',
        action='store_true',
        help='publish legacy event_array_msgs/EventArray topics as event_camera_msgs/EventPacket '
        '(the same fields; done anyway where event_array_msgs is not installed)',
    )
    args = parser.parse_args(ours)
    args.ros_args = ros_args
    return args


def _options(args: argparse.Namespace) -> ReplayOptions:
    if args.step_count < 1:
        raise ValueError(f'--step-count must be >= 1, got {args.step_count}')
    return ReplayOptions(
        rate=args.rate,
        loop=args.loop,
        clock=args.clock,
        topics=frozenset(args.topics) if args.topics else None,
        remap=dict(parse_remap(spec) for spec in args.remap),
        step=args.step,
        step_frame_topic=args.step_frame_topic,
        step_answer_topic=args.step_answer_topic,
        step_count=args.step_count,
        step_timeout_s=args.step_timeout,
        wait_for_subscribers_s=args.wait_for_subscribers,
        qos_depth=args.qos_depth,
        as_event_packet=args.as_event_packet,
    )


def _fail(text: str) -> int:
    print(f'bag_replay: error: {text}', file=sys.stderr, flush=True)
    return 2


def describe_error(error: BaseException) -> str:
    """Our own errors (ValueError and its subclasses, OSError) say what to do; anything else came
    out of a storage library reading bytes it did not expect."""
    if isinstance(error, (ValueError, OSError)):
        return str(error)
    return (
        f'the bag looks truncated or corrupt ({type(error).__name__}: {error}); '
        're-record or re-index it (mcap recover / ros2 bag reindex)'
    )


def _run_ros(
    args: argparse.Namespace,
    options: ReplayOptions,
    topics: dict[str, str],
    classes: dict[str, type],
    first_pass: Iterator[BagMessage],
    frame_topic: str | None,
    stop: threading.Event,
) -> int:
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    from rclpy.signals import SignalHandlerOptions

    # Reliable matches both reliable and best-effort subscribers (metavision-style event QoS).
    qos = QoSProfile(
        depth=options.qos_depth,
        history=HistoryPolicy.KEEP_LAST,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.VOLATILE,
    )
    context = rclpy.context.Context()
    rclpy.init(
        args=['bag_replay', *args.ros_args],
        context=context,
        signal_handler_options=SignalHandlerOptions.NO,
    )
    node = executor = None
    try:
        node = rclpy.create_node('bag_replay', context=context)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        publishers = {
            t: node.create_publisher(classes[t], options.remap.get(t, t), qos) for t in topics
        }
        clock_publisher = None
        if options.clock:
            from rosgraph_msgs.msg import Clock

            clock_publisher = node.create_publisher(Clock, CLOCK_TOPIC, 10)
        answered = [0]
        answer_subscription = None
        if options.step:
            from sensor_msgs.msg import Image

            def on_answer(_raw: bytes) -> None:
                answered[0] += 1

            answer_subscription = node.create_subscription(
                Image, options.step_answer_topic, on_answer, QoSProfile(depth=1000), raw=True
            )

        last_spin = [float('-inf')]

        def wait(seconds: float) -> None:
            if answer_subscription is not None:  # step mode: the answers are taken while waiting
                executor.spin_once(timeout_sec=max(seconds, 0.0))
                return
            # Nothing to take but the publishers' QoS events: handled ten times a second, the
            # rest slept. Spinning rclpy's Python executor between every two messages (it builds
            # its wait set on each call) took 19 % of a core at bags/davis346_cars' 1,400
            # messages a second.
            now = time.monotonic()
            if now - last_spin[0] >= 0.1:
                last_spin[0] = now
                executor.spin_once(timeout_sec=0.0)
            if seconds > 0:
                time.sleep(seconds)

        # Volatile topics drop what is published before a subscriber matched: wait for the graph
        # first.
        awaited = [p for t, p in publishers.items() if 'ground_truth' not in t]
        deadline = time.monotonic() + options.wait_for_subscribers_s
        while (
            not stop.is_set()
            and time.monotonic() < deadline
            and not (
                all(p.get_subscription_count() > 0 for p in awaited)
                and (answer_subscription is None or answer_subscription.get_publisher_count() > 0)
            )
        ):
            wait(0.05)
        lonely = [p.topic_name for p in awaited if p.get_subscription_count() == 0]
        if lonely and options.wait_for_subscribers_s > 0:
            node.get_logger().warning(f'no subscriber on {lonely}; replaying anyway')

        def publish(message: BagMessage) -> None:
            if clock_publisher is not None:
                clock = Clock()
                clock.clock.sec, clock.clock.nanosec = divmod(message.t_ns, 1_000_000_000)
                clock_publisher.publish(clock)
            publishers[message.topic].publish(message.raw)

        passes = [first_pass]
        # A looped bag that fits in LOOP_CACHE_BYTES is read once and its messages kept: opened
        # again on every pass (its typestore built, its metadata parsed), bags/davis346_cars took
        # a third of the replay's CPU at 1.2x.
        kept: list[BagMessage] = []
        if options.loop and bag_bytes(args.bag) <= LOOP_CACHE_BYTES:
            kept = [m for m in passes.pop() if m.topic in publishers]

        def messages() -> Iterable[BagMessage]:
            if kept:
                return iter(kept)
            selected = passes.pop() if passes else read_bag(args.bag)[1]
            return (m for m in selected if m.topic in publishers)

        # the bag's messages and rclpy out of the collector's reach (deblursr_ros.node's
        # freeze_startup_heap): a full collection over them stalled the replay for 40 ms once in
        # a 40 s replay of bags/davis346_cars, a burst of late frames for the node
        gc.collect()
        gc.freeze()
        stats = replay(
            messages,
            publish,
            options,
            stop,
            wait,
            lambda: answered[0],
            frame_topic,
            node.get_logger().warning,
        )
        if not stop.is_set():
            for publisher in publishers.values():  # let reliable readers take the tail of the bag
                publisher.wait_for_all_acked(rclpy.duration.Duration(seconds=1.0))
        node.get_logger().info(
            f'published {stats.published} messages in {stats.publish_span_s:.3f} s '
            f'({stats.frames} frames, '
            f'{stats.answers} answers, '
            f'{stats.step_timeouts} step timeouts){" - stopped" if stats.stopped else ""}'
        )
        return 0
    except Exception as error:  # noqa: BLE001 - a bag that breaks half-way ends here, with why
        return _fail(f'replay of {args.bag} failed: {describe_error(error)}')
    finally:
        if executor is not None:
            executor.shutdown(timeout_sec=0.5)
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown(context=context)


def main(argv: Sequence[str] | None = None) -> int:
    args = _parse_args(sys.argv[1:] if argv is None else argv)
    stop = threading.Event()

    def on_signal(_signum: int, _frame: FrameType | None) -> None:
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    try:
        options = _options(args)
        topics, first_pass = read_bag(args.bag)
        if options.topics is not None:
            missing = sorted(options.topics - set(topics))
            if missing:
                raise ValueError(
                    f'--topics {missing} not in the bag; its topics are {sorted(topics)}'
                )
            topics = {t: m for t, m in topics.items() if t in options.topics}
        frame_topic = pick_frame_topic(topics, options.step_frame_topic) if options.step else None
        classes = publish_classes(
            topics,
            options.as_event_packet,
            lambda text: print(f'bag_replay: {text}', file=sys.stderr, flush=True),
        )
    except Exception as error:  # noqa: BLE001 - every failure to open the bag ends here
        return _fail(f'cannot replay {args.bag}: {describe_error(error)}')
    return _run_ros(args, options, topics, classes, first_pass, frame_topic, stop)


if __name__ == '__main__':
    sys.exit(main())
