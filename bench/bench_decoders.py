"""Decoder throughput: the real recordings (the folder DEBLURSR_REAL_DATA names, docs/DATA.md;
messages deserialized first, so only decoding is timed) and large synthetic packets. Prints a
table, writes bench/results/decoders.json.

    tools/run.sh .venv/bin/python bench/bench_decoders.py [--events 2000000] [--repeat 5]
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
from common import machine_info

from deblursr_core.events import make_events
from deblursr_ros import EventDecoder
from deblursr_ros.bagio import open_bag
from deblursr_ros.decoders import jit
from deblursr_ros.decoders.encode import (
    encode_evt3,
    encode_libcaer,
    encode_libcaer_cmp,
    encode_mono,
)

ROOT = Path(__file__).resolve().parents[1]
REAL = Path(os.environ.get('DEBLURSR_REAL_DATA') or ROOT.parent / 'shared' / 'data' / 'real')
REAL = REAL / 'ros_event_camera_py'
# evt3 and libcaer_cmp: the numba state machine (the default) and the numpy reference
STATEFUL = ('evt3', 'libcaer_cmp')  # the encodings with a compiled decoder
STATEFUL_DECODERS = ('numba', 'numpy') if jit.AVAILABLE else ('numpy',)
TARGETS_MEV_S = {'evt3': 20.0, 'libcaer_cmp': 20.0, 'mono': 100.0}


def synthetic_events(n: int, width: int, height: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = np.sort(rng.integers(0, 4_000_000, n)) * 1000  # 4 s of events on the us grid
    return make_events(
        t, rng.integers(0, width, n), rng.integers(0, height, n), rng.choice([-1, 1], n)
    )


def evt3_vector_packet(n_words: int, seed: int = 0) -> bytes:
    """evt3 with VECT_12 words (about 6 events each) on random rows, 1 us apart: a busy
    sensor's stream. Groups of ADDR_Y, VECT_BASE_X, VECT_12, TIME_HIGH, TIME_LOW."""
    rng = np.random.default_rng(seed)
    groups = n_words // 5
    t_us = np.arange(groups)
    words = np.empty((groups, 5), dtype='<u2')
    words[:, 0] = 0x0000 | rng.integers(0, 480, groups)  # ADDR_Y
    words[:, 1] = 0x3000 | rng.integers(0, 2, groups) << 11 | rng.integers(0, 600, groups)
    words[:, 2] = 0x4000 | rng.integers(0, 1 << 12, groups)  # VECT_12
    words[:, 3] = 0x8000 | (t_us >> 12) & 0xFFF  # TIME_HIGH
    words[:, 4] = 0x6000 | t_us & 0xFFF  # TIME_LOW
    return words.reshape(-1).tobytes()


def time_decode(
    msgs: list, repeat: int, batch: bool = False, compiled: bool | None = None
) -> tuple[float, float, int]:
    """Best of ``repeat`` runs over all messages with a fresh decoder: (wall seconds, CPU
    seconds of this process, events). CPU time leaves out the waits for a core that the other
    jobs of a shared machine cause. ``batch``: one ``decode_many`` call instead of one
    ``decode`` per message. ``compiled``: EventDecoder's choice of evt3 / libcaer_cmp decoder."""
    wall, cpu, n = float('inf'), float('inf'), 0
    EventDecoder(compiled).decode(msgs[0])  # numba compiles (or loads its cache) on first use
    for _ in range(repeat):
        dec = EventDecoder(compiled)
        w0, c0 = time.perf_counter(), time.process_time()
        n = dec.decode_many(msgs).size if batch else sum(dec.decode(m).size for m in msgs)
        wall = min(wall, time.perf_counter() - w0)
        cpu = min(cpu, time.process_time() - c0)
    return wall, cpu, n


def real_cases() -> list[tuple[str, str, list, bool]]:
    cases = []
    for name in ('test_events_1', 'test_events_2'):
        path = REAL / name
        if not path.is_dir():
            continue
        with open_bag(path) as bag:
            msgs = [bag.deserialize(raw, mt) for _, mt, _, raw in bag.messages()]
        cases.append((f'real {name} ({len(msgs)} msgs)', msgs[0].encoding, msgs, False))
        cases.append((f'real {name} decode_many', msgs[0].encoding, msgs, True))
    return cases


def synthetic_cases(n: int) -> list[tuple[str, str, list, bool]]:
    def msg(encoding: str, data: bytes, time_base: int = 0, w: int = 640, h: int = 480):
        return SimpleNamespace(
            encoding=encoding,
            events=data,
            time_base=time_base,
            width=w,
            height=h,
            is_bigendian=False,
        )

    ev = synthetic_events(n, 640, 480)
    small = synthetic_events(n, 346, 260)
    cases = [
        (f'synthetic evt3 1 packet {n:,} ev', 'evt3', [msg('evt3', encode_evt3(ev))]),
        (
            f'synthetic evt3 VECT_12 {n // 6 * 5:,} words',
            'evt3',
            [msg('evt3', evt3_vector_packet(n // 6 * 5))],
        ),
        (
            f'synthetic libcaer_cmp 1 packet {small.size:,} ev',
            'libcaer_cmp',
            [msg('libcaer_cmp', encode_libcaer_cmp(small, 0), 0, 346, 260)],
        ),
        (f'synthetic mono 1 packet {n:,} ev', 'mono', [msg('mono', encode_mono(ev, 0))]),
        (
            f'synthetic libcaer 1 packet {n:,} ev',
            'libcaer',
            [msg('libcaer', encode_libcaer(ev, 0))],
        ),
    ]
    return [(*case, False) for case in cases]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--events', type=int, default=2_000_000, help='synthetic packet size')
    parser.add_argument('--repeat', type=int, default=5, help='best of this many runs')
    parser.add_argument('--out', type=Path, default=ROOT / 'bench' / 'results' / 'decoders.json')
    args = parser.parse_args(argv)
    rows = []
    print(
        f'{"case":<44} {"encoding":<12} {"decoder":<7} {"events":>10} {"wall ms":>8} '
        f'{"Mev/s":>6} {"cpu ms":>8} {"Mev/s":>6} {"target":>6}'
    )
    runs = [
        (*case, decoder)
        for case in real_cases() + synthetic_cases(args.events)
        for decoder in (STATEFUL_DECODERS if case[1] in STATEFUL else ('numpy',))
    ]
    for label, encoding, msgs, batch, decoder in runs:
        seconds, cpu_seconds, n = time_decode(msgs, args.repeat, batch, decoder == 'numba')
        rate = n / seconds / 1e6
        cpu_rate = n / max(cpu_seconds, 1e-9) / 1e6
        # the target applies to the default decoder; the numpy reference rows are for comparison
        default = decoder == STATEFUL_DECODERS[0] or encoding not in STATEFUL
        target = TARGETS_MEV_S.get(encoding) if default else None
        target_text = '' if target is None else f'{target:.0f}'
        rows.append(
            dict(
                case=label,
                encoding=encoding,
                decoder=decoder,
                events=n,
                messages=len(msgs),
                decode_many=batch,
                seconds=seconds,
                mev_per_s=rate,
                cpu_seconds=cpu_seconds,
                cpu_mev_per_s=cpu_rate,
                target_mev_per_s=target,
            )
        )
        print(
            f'{label:<44} {encoding:<12} {decoder:<7} {n:>10,} {seconds * 1e3:>8.1f} {rate:>6.1f} '
            f'{cpu_seconds * 1e3:>8.1f} {cpu_rate:>6.1f} {target_text:>6}'
        )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(
        json.dumps(
            dict(
                machine=machine_info(),
                repeat=args.repeat,
                rows=rows,
            ),
            indent=2,
        )
    )
    print(f'wrote {args.out}')


if __name__ == '__main__':
    main()
