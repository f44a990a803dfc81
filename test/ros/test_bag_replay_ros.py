"""bag_replay as a real process against a subscriber in this one: every bag format, timing, topic
choice, /clock, stopping on signals, and bad bags."""

from __future__ import annotations

import re
import shutil
import signal
import subprocess
import time
from pathlib import Path

import pytest

pytest.importorskip('rclpy')
pytest.importorskip('event_camera_msgs.msg')

from event_camera_msgs.msg import EventPacket
from fastdds_shm import left_behind, mapped_segments, segments_now
from rclpy.serialization import deserialize_message
from recordings import real, skip_reason
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Image

from deblursr_ros.bagio import open_bag
from deblursr_ros.tools.demo import Recorder, executable

pytestmark = pytest.mark.ros


@pytest.fixture(autouse=True)
def _isolated_graph(ros_env: dict[str, str]) -> None:
    """A fresh ROS_DOMAIN_ID on loopback for each test (test/conftest.py), given to the replay."""


REPO = Path(__file__).resolve().parents[2]
REAL = real('ros_event_camera_py')
EVENTS_2 = REPO / 'bags' / 'test_events_2'  # MCAP, empty storage id, schema rosbags cannot parse
SYNTHETIC = REPO / 'bags' / 'synthetic'
REPLAY = executable('bag_replay', 'deblursr_ros.tools.bag_replay')


def _replay(*args: str, timeout_s: float = 30.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [*REPLAY, *args], capture_output=True, text=True, timeout=timeout_s, check=False
    )


def _recorded(bag: Path) -> list[tuple[str, int, bytes]]:
    with open_bag(bag) as reader:
        return [(topic, t_ns, bytes(raw)) for topic, _m, t_ns, raw in reader.messages()]


def _same_cdr(received: list[bytes], recorded: list[bytes]) -> bool:
    """Byte for byte, but for the padding to a 4-byte boundary that the middleware may append."""
    return len(received) == len(recorded) and all(
        got[: len(raw)] == raw and len(got) - len(raw) < 4 and not any(got[len(raw) :])
        for got, raw in zip(received, recorded, strict=True)
    )


def _wait_for(condition, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.05)
    return condition()


@pytest.mark.parametrize(
    'bag',
    [
        pytest.param(REAL / 'test_events_1', id='sqlite3'),
        pytest.param(REAL / 'test_events_1.bag', id='ros1'),
    ],
)
def test_replay_publishes_the_recorded_bytes_of_every_bag_format_in_order(bag: Path) -> None:
    if not bag.exists():
        pytest.skip(skip_reason(bag))
    expected = [raw for _t, _s, raw in _recorded(bag)]
    with Recorder({'/replayed/events': EventPacket}) as recorder:
        done = _replay(
            str(bag), '--rate', '0', '--remap', '/event_camera/events:=/replayed/events'
        )
        assert done.returncode == 0, done.stderr
        assert _wait_for(lambda: recorder.count('/replayed/events') == len(expected), 10.0)
        assert _same_cdr(recorder.messages['/replayed/events'], expected)


def test_rate_factor_divides_the_recorded_gaps() -> None:
    recorded = _recorded(EVENTS_2)
    span_s = (recorded[-1][1] - recorded[0][1]) * 1e-9  # 0.99 s
    with Recorder({'/event_camera/events': EventPacket}) as recorder:
        done = _replay(str(EVENTS_2), '--rate', '2')
        assert done.returncode == 0, done.stderr
        assert _wait_for(lambda: recorder.count('/event_camera/events') == len(recorded), 10.0)
        arrivals = recorder.arrivals_s['/event_camera/events']
        assert _same_cdr(
            recorder.messages['/event_camera/events'], [raw for _t, _s, raw in recorded]
        )
    # Paced, not as fast as possible: no message goes out before its time (record time / rate
    # after the first), so a load can only stretch the span the replay reports from its own
    # publish times (an unpaced replay takes milliseconds). The arrivals at a subscriber are no
    # measure of it: they spanned 0.23 s for the 0.495 s once (a reader that matched the writer
    # late would take the first messages in one burst). The factor's arithmetic is checked
    # against a fake clock (test_bag_replay.py).
    reported = re.search(r'published (\d+) messages in ([0-9.]+) s', done.stderr + done.stdout)
    assert reported is not None, done.stderr
    assert int(reported[1]) == len(recorded) == len(arrivals)
    assert float(reported[2]) >= 0.99 * span_s / 2, reported[0]


def test_topic_selection_remap_and_clock() -> None:
    recorded = _recorded(SYNTHETIC)
    frames = [(t, raw) for topic, t, raw in recorded if topic == '/event_camera/image_raw']
    topics = {'/renamed/image_raw': Image, '/event_camera/events': EventPacket, '/clock': Clock}
    with Recorder(topics) as recorder:
        done = _replay(
            str(SYNTHETIC),
            '--rate',
            '0',
            '--topics',
            '/event_camera/image_raw',
            '--clock',
            '--remap',
            '/event_camera/image_raw:=/renamed/image_raw',
        )
        assert done.returncode == 0, done.stderr
        assert _wait_for(lambda: recorder.count('/clock') == len(frames), 10.0)
        assert _same_cdr(recorder.messages['/renamed/image_raw'], [raw for _t, raw in frames])
        assert recorder.messages['/event_camera/events'] == []
        clocks = [deserialize_message(raw, Clock) for raw in recorder.messages['/clock']]
    # /clock carries each message's record time, published just before it.
    assert [c.clock.sec * 1_000_000_000 + c.clock.nanosec for c in clocks] == [
        t for t, _raw in frames
    ]


def test_a_looping_replay_publishes_the_recorded_bytes_again_on_every_pass() -> None:
    # a small bag is read once and its messages kept for the later passes
    expected = [raw for _t, _s, raw in _recorded(EVENTS_2)]
    with Recorder({'/event_camera/events': EventPacket}) as recorder:
        replay = subprocess.Popen(
            [*REPLAY, str(EVENTS_2), '--loop', '--rate', '4'],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        try:
            assert _wait_for(
                lambda: recorder.count('/event_camera/events') >= 3 * len(expected), 30.0
            )
        finally:
            replay.send_signal(signal.SIGINT)
            replay.wait(timeout=60.0)
        received = recorder.messages['/event_camera/events'][: 3 * len(expected)]
    assert _same_cdr(received, expected * 3)


@pytest.mark.parametrize('signum', [signal.SIGINT, signal.SIGTERM], ids=['SIGINT', 'SIGTERM'])
def test_a_signal_stops_a_looping_replay_leaving_nothing_of_its_own_behind(signum: int) -> None:
    # Only the replay's own shared-memory files are checked (fastdds_shm.py): other DDS processes
    # on the machine come and go meanwhile. How fast it stops is a benchmark figure, not a test's;
    # the wait below only guards against a hang.
    with Recorder({'/event_camera/events': EventPacket}) as recorder:
        before = segments_now()  # the recorder's files and anyone else's: not the replay's
        replay = subprocess.Popen(
            [*REPLAY, str(EVENTS_2), '--loop'],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        try:
            assert _wait_for(lambda: recorder.count('/event_camera/events') > 10, 30.0)
            own = mapped_segments(replay.pid) - before
            replay.send_signal(signum)
            code = replay.wait(timeout=60.0)
        finally:
            if replay.poll() is None:
                replay.kill()
                replay.wait()
        output = replay.stdout.read()
    assert code == 0, output
    assert 'stopped' in output
    assert {s for s in own if 'port' not in s}, f'no shared-memory segment of its own: {own}'
    assert left_behind(own) == set()


@pytest.fixture
def truncated_bag(tmp_path: Path) -> Path:
    bag = tmp_path / 'truncated'
    shutil.copytree(EVENTS_2, bag)
    data = bag / 'test_events_2_0.mcap'
    data.write_bytes(data.read_bytes()[: data.stat().st_size // 2])
    return bag


@pytest.fixture
def corrupt_bag(tmp_path: Path) -> Path:
    """The summary is intact, but 64 KB inside a chunk in the middle (message records, their
    headers included) are overwritten: found only once the replay reaches them."""
    from mcap.reader import make_reader

    bag = tmp_path / 'corrupt'
    shutil.copytree(EVENTS_2, bag)
    path = bag / 'test_events_2_0.mcap'
    with path.open('rb') as stream:
        chunks = make_reader(stream).get_summary().chunk_indexes
    offset = sorted(c.chunk_start_offset for c in chunks)[len(chunks) // 2]
    data = bytearray(path.read_bytes())
    data[offset + 100_000 : offset + 165_536] = b'\xff' * 65_536
    path.write_bytes(bytes(data))
    return bag


def test_a_truncated_bag_ends_the_replay_with_a_clear_error(truncated_bag: Path) -> None:
    done = _replay(str(truncated_bag), '--rate', '0', timeout_s=20.0)
    assert done.returncode == 2
    assert f'bag_replay: error: cannot replay {truncated_bag}' in done.stderr
    assert 'truncated or corrupt' in done.stderr


def test_a_bag_corrupt_in_the_middle_ends_the_replay_with_a_clear_error(corrupt_bag: Path) -> None:
    done = _replay(str(corrupt_bag), '--rate', '0', '--wait-for-subscribers', '0', timeout_s=20.0)
    assert done.returncode == 2
    assert f'bag_replay: error: replay of {corrupt_bag} failed' in done.stderr


def test_a_missing_bag_is_named_in_the_error(tmp_path: Path) -> None:
    done = _replay(str(tmp_path / 'nothing'), timeout_s=20.0)
    assert done.returncode == 2
    assert 'does not exist: pass a rosbag2 folder' in done.stderr


def _legacy_bag(tmp_path: Path) -> Path:
    """bags/test_events_2 with its events recorded as the legacy event_array_msgs/EventArray (the
    same fields, so the same bytes)."""
    from deblursr_ros.bagio import BagWriter

    out = tmp_path / 'legacy'
    with BagWriter(out) as writer:
        for topic, t_ns, raw in _recorded(EVENTS_2):
            writer.write(topic, 'event_array_msgs/msg/EventArray', t_ns, raw)
    return out


def test_a_legacy_event_array_bag_is_replayed_as_event_packets_on_request(tmp_path: Path) -> None:
    bag = _legacy_bag(tmp_path)
    expected = [raw for _topic, _t, raw in _recorded(bag)]
    with Recorder({'/event_camera/events': EventPacket}) as recorder:
        done = _replay(str(bag), '--rate', '0', '--as-event-packet')
        assert done.returncode == 0, done.stderr
        assert _wait_for(lambda: recorder.count('/event_camera/events') == len(expected), 10.0)
        assert _same_cdr(recorder.messages['/event_camera/events'], expected)


def test_a_legacy_event_array_bag_keeps_its_type_where_the_package_is_installed(
    tmp_path: Path,
) -> None:
    bag = _legacy_bag(tmp_path)
    try:
        from event_array_msgs.msg import EventArray as published
    except ImportError:  # replayed as EventPacket, saying so
        published = EventPacket
    expected = [raw for _topic, _t, raw in _recorded(bag)]
    with Recorder({'/event_camera/events': published}) as recorder:
        done = _replay(str(bag), '--rate', '0')
        assert done.returncode == 0, done.stderr
        assert _wait_for(lambda: recorder.count('/event_camera/events') == len(expected), 10.0)
    if published is EventPacket:
        assert 'publishing it as event_camera_msgs/msg/EventPacket' in done.stderr
