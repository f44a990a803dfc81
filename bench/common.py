"""What every bench records about the machine it ran on (the JSON's `machine` entry), and the
process set-up every bench shares: glibc's malloc tuned as the node and the CLI tune it
(``deblursr_core.allocator``), so a bench measures what they run."""

from __future__ import annotations

import argparse
import os
import platform
from pathlib import Path
from typing import Any

import numpy as np

from deblursr_core.allocator import tune_allocator

__all__ = ['machine_info', 'serialized_dvs_array']

ALLOCATOR_TUNED = tune_allocator()


def cpu_model() -> tuple[str, list[str]]:
    """The CPU's model name and the vector extensions that change the float kernels (AVX2,
    AVX-512 and its BF16, AMX) from /proc/cpuinfo; ('', []) where there is none."""
    try:
        text = Path('/proc/cpuinfo').read_text()
    except OSError:
        return '', []
    name = next(
        (ln.split(':', 1)[1].strip() for ln in text.splitlines() if 'model name' in ln), ''
    )
    flags_line = next((ln for ln in text.splitlines() if ln.startswith('flags')), '')
    flags = set(flags_line.split(':', 1)[-1].split())
    wanted = ('avx2', 'avx512f', 'avx512_bf16', 'amx_tile')
    return name, [f for f in wanted if f in flags]


def machine_info(**extra: Any) -> dict[str, Any]:
    """Cores, processor (model name and vector extensions), versions, OMP_NUM_THREADS,
    OMP_WAIT_POLICY and GOMP_SPINCOUNT, the 1-minute load average now, plus `extra` (bench-specific entries such
    as torch threads or device)."""
    name, vector = cpu_model()
    return dict(
        cpu_count=os.cpu_count(),
        processor=platform.processor() or platform.machine(),
        cpu_model=name,
        cpu_vector_extensions=vector,
        python=platform.python_version(),
        numpy=np.__version__,
        omp_num_threads=os.environ.get('OMP_NUM_THREADS'),
        omp_wait_policy=os.environ.get('OMP_WAIT_POLICY'),
        gomp_spincount=os.environ.get('GOMP_SPINCOUNT'),  # deblursr_core/openmp.py
        load_average_1min=os.getloadavg()[0],
        allocator_tuned=ALLOCATOR_TUNED,
        **extra,
    )


def add_model_arguments(parser: argparse.ArgumentParser, threads: int) -> None:
    """--model, --estimate and --threads: which shipped model a bench deblurs with, whether it
    estimates the threshold, on how many threads (default ``threads``)."""
    parser.add_argument('--model', default='fast', help="a shipped name ('fast', 'default')")
    parser.add_argument('--estimate', action='store_true', help='estimate c (default: given)')
    parser.add_argument('--threads', type=int, default=threads)


def serialized_dvs_array(
    store: Any, t_ns: np.ndarray, x: np.ndarray, y: np.ndarray, on: np.ndarray, stamp_ns: int = 0,
    height: int = 260, width: int = 346,
) -> bytes:  # fmt: skip
    """A dvs_msgs/EventArray of these events (one Event object each) as rosbags serializes it:
    ``store`` a typestore with the event types (``deblursr_ros.msgdefs.typestore``)."""
    Time, Header = store.types['builtin_interfaces/msg/Time'], store.types['std_msgs/msg/Header']
    Event = store.types['dvs_msgs/msg/Event']
    events = [
        Event(int(a), int(b), Time(int(t // 10**9), int(t % 10**9)), bool(p))
        for t, a, b, p in zip(t_ns, x, y, on, strict=True)
    ]
    stamp = Time(stamp_ns // 10**9, stamp_ns % 10**9)
    msg = store.types['dvs_msgs/msg/EventArray'](Header(stamp, 'dvs'), height, width, events)
    return bytes(store.serialize_cdr(msg, 'dvs_msgs/msg/EventArray'))
