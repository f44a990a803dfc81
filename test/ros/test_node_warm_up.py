"""The node's start-up warm-up covers every compiled kernel a live stream calls.

numba compiles (or loads from its cache) one specialization per argument type, and a read-only
array is another type than a writable one: the events read in place from a message's bytes and
a static window's frames are read-only. A kernel left to its first packet or its first published
window is compiled or loaded there, on the node's threads (seconds to compile, tens of
milliseconds to load), and the stream's first windows queue behind it. Each check runs in a
fresh process: in this one, other tests have already called the kernels.
"""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from recordings import needs, real

from deblursr_ros.decoders import jit

REPO = Path(__file__).resolve().parents[2]
EVT3 = real('ros_event_camera_py', 'test_events_1')

# warm up as the node does, then the live path: events read in place and decoded, a window's
# frames and a static window's read-only frames converted to the output encoding
SCRIPT = textwrap.dedent(
    """
    import sys
    import numpy as np
    from deblursr_core import EDI
    from deblursr_ros import EventDecoder, images
    from deblursr_ros.bagio import open_bag
    from deblursr_ros.decoders import jit
    from deblursr_ros.decoders.cdr import read_event_message
    from deblursr_ros.pipeline import static_frames

    jit.warm_up()
    images.warm_up(('mono8',))
    kernels = {
        'cmp_decode': jit._cmp_decode,
        'cmp_count': jit._cmp_count,
        'evt3_decode': jit._evt3_decode,
        'evt3_count': jit._evt3_count,
        'quantize': images._quantize_compiled,
    }
    before = {name: len(k.signatures) for name, k in kernels.items()}
    decoder = EventDecoder()
    for path in sys.argv[1:]:
        with open_bag(path) as bag:
            for _, msgtype, _, raw in bag.messages():
                if msgtype.endswith(('/EventPacket', '/EventArray')):
                    decoder.decode(read_event_message(raw, msgtype))
    frames = np.random.default_rng(0).random((3, 6, 8), dtype=np.float32)
    images.luminance_stack_to_fields(frames, 'mono8')
    static = static_frames(EDI(), frames[0], 3, 1)
    assert not static.flags.writeable
    images.luminance_stack_to_fields(static[:1], 'mono8')
    grown = {n: len(k.signatures) - before[n] for n, k in kernels.items()}
    print('events', decoder.counters.events)
    print('new signatures', {n: g for n, g in grown.items() if g})
    """
)


def _live_path(*bags: Path) -> str:
    done = subprocess.run(
        [sys.executable, '-c', SCRIPT, *map(str, bags)],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    return done.stdout


@pytest.mark.skipif(not jit.AVAILABLE, reason='numba is not installed')
def test_a_davis_stream_compiles_nothing_after_the_warm_up() -> None:
    out = _live_path(REPO / 'bags' / 'davis346_cars')
    assert 'new signatures {}' in out, out
    assert int(out.split('events ')[1].split()[0]) > 0


@needs(EVT3)
@pytest.mark.skipif(not jit.AVAILABLE, reason='numba is not installed')
def test_an_evt3_stream_compiles_nothing_after_the_warm_up() -> None:
    out = _live_path(EVT3)
    assert 'new signatures {}' in out, out
    assert int(out.split('events ')[1].split()[0]) > 300_000
