"""What every bench records about the machine it ran on (the JSON's `machine` entry)."""

from __future__ import annotations

import os
import platform
from typing import Any

import numpy as np

__all__ = ['machine_info']


def machine_info(**extra: Any) -> dict[str, Any]:
    """Cores, processor, versions, OMP_NUM_THREADS and the 1-minute load average now, plus
    `extra` (bench-specific entries such as torch threads or device)."""
    return dict(
        cpu_count=os.cpu_count(),
        processor=platform.processor() or platform.machine(),
        python=platform.python_version(),
        numpy=np.__version__,
        omp_num_threads=os.environ.get('OMP_NUM_THREADS'),
        load_average_1min=os.getloadavg()[0],
        **extra,
    )
