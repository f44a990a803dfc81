"""Decoder throughput: the real recordings (../shared/data/real, messages deserialized first, so
only decoding is timed) and large synthetic packets. Prints a table, writes
bench/results/decoders.json.

    tools/run.sh .venv/bin/python bench/bench_decoders.py [--events 2000000] [--repeat 5]
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from deblursr_core.events import make_events
from deblursr_ros import EventDecoder
from deblursr_ros.bagio import open_bag
from deblursr_ros.decoders.encode import encode_evt3, encode_libcaer, encode_libcaer_cmp, encode_mono

ROOT = Path(__file__).resolve().parents[1]
REAL = ROOT / '..' / 'shared' / 'data' / 'real' / 'ros_event_camera_py'
TARGETS_MEV_S = {'evt3': 20.0, 'libcaer_cmp': 20.0, 'mono': 100.0}


def synthetic_events(n: int, width: int, height: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = np.sort(rng.integers(0, 4_000_000, n)) * 1000  # 4 s of events on the us grid
    return make_events(t, rng.integers(0, width, n), rng.integers(0, height, n),
                       rng.choice([-1, 1], n))


def evt3_vector_packet(n_words: int, seed: int = 0) -> bytes:
    """evt3 with VECT_12 words (about 6 events each) on random rows: a busy sensor's stream."""
    rng = np.random.default_rng(seed)
    groups = n_words // 4
    words = np.empty((groups, 4), dtype='<u2')
    words[:, 0] = 0x0000 | rng.integers(0, 480, groups)  # ADDR_Y
    words[:, 1] = 0x3000 | rng.integers(0, 2, groups) << 11 | rng.integers(0, 600, groups)
    words[:, 2] = 0x4000 | rng.integers(0, 1 << 12, groups)  # VECT_12
    words[:, 3] = 0x6000 | (np.arange(groups) & 0xFFF)  # TIME_LOW
    head = np.array([0x8000, 0x6000], dtype='<u2')
    return np.concatenate([head, words.reshape(-1)]).tobytes()


def time_decode(msgs: list, repeat: int) -> tuple[float, int]:
    """Best of ``repeat`` runs over all messages with a fresh decoder: (seconds, events)."""
    best, n = float('inf'), 0
    for _ in range(repeat):
        dec = EventDecoder()
        t0 = time.perf_counter()
        n = sum(dec.decode(m).size for m in msgs)
        best = min(best, time.perf_counter() - t0)
    return best, n


def real_cases() -> list[tuple[str, str, list]]:
    cases = []
    for name in ('test_events_1', 'test_events_2'):
        path = REAL / name
        if not path.is_dir():
            continue
        with open_bag(path) as bag:
            msgs = [bag.deserialize(raw, mt) for _, mt, _, raw in bag.messages()]
        cases.append((f'real {name} ({len(msgs)} msgs)', msgs[0].encoding, msgs))
    return cases


def synthetic_cases(n: int) -> list[tuple[str, str, list]]:
    def msg(encoding: str, data: bytes, time_base: int = 0, w: int = 640, h: int = 480):
        return SimpleNamespace(encoding=encoding, events=data, time_base=time_base, width=w,
                               height=h, is_bigendian=False)

    ev = synthetic_events(n, 640, 480)
    small = synthetic_events(n, 346, 260)
    return [
        (f'synthetic evt3 1 packet {n:,} ev', 'evt3', [msg('evt3', encode_evt3(ev))]),
        (f'synthetic evt3 VECT_12 {n // 6 * 4:,} words', 'evt3',
         [msg('evt3', evt3_vector_packet(n // 6 * 4))]),
        (f'synthetic libcaer_cmp 1 packet {small.size:,} ev', 'libcaer_cmp',
         [msg('libcaer_cmp', encode_libcaer_cmp(small, 0), 0, 346, 260)]),
        (f'synthetic mono 1 packet {n:,} ev', 'mono', [msg('mono', encode_mono(ev, 0))]),
        (f'synthetic libcaer 1 packet {n:,} ev', 'libcaer', [msg('libcaer', encode_libcaer(ev, 0))]),
    ]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--events', type=int, default=2_000_000, help='synthetic packet size')
    parser.add_argument('--repeat', type=int, default=5, help='best of this many runs')
    parser.add_argument('--out', type=Path, default=ROOT / 'bench' / 'results' / 'decoders.json')
    args = parser.parse_args(argv)
    rows = []
    print(f'{"case":<44} {"encoding":<12} {"events":>10} {"ms":>9} {"Mev/s":>8} {"target":>7}')
    for label, encoding, msgs in real_cases() + synthetic_cases(args.events):
        seconds, n = time_decode(msgs, args.repeat)
        rate = n / seconds / 1e6
        target = TARGETS_MEV_S.get(encoding)
        rows.append(dict(case=label, encoding=encoding, events=n, seconds=seconds,
                         mev_per_s=rate, target_mev_per_s=target))
        print(f'{label:<44} {encoding:<12} {n:>10,} {seconds * 1e3:>9.1f} {rate:>8.1f} '
              f'{"" if target is None else f"{target:.0f}":>7}')
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(dict(
        machine=dict(cpu_count=os.cpu_count(), python=platform.python_version(),
                     numpy=np.__version__, omp_num_threads=os.environ.get('OMP_NUM_THREADS')),
        repeat=args.repeat, rows=rows), indent=2))
    print(f'wrote {args.out}')


if __name__ == '__main__':
    main()
