"""deblursr_core sets libgomp's spin count on import where it can (openmp.py): torch not loaded
yet and no wait policy of the user's in the environment; never over a user's setting."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
PROBE = (
    'import os, sys\n'
    '{before}\n'
    'import deblursr_core\n'
    'from deblursr_core import openmp\n'
    "print(os.environ.get('OMP_WAIT_POLICY'), os.environ.get('GOMP_SPINCOUNT'), openmp.SET_HERE)\n"
)


def _probe(before: str = '', **env: str) -> str:
    clean = {k: v for k, v in os.environ.items() if k not in ('OMP_WAIT_POLICY', 'GOMP_SPINCOUNT')}
    done = subprocess.run(
        [sys.executable, '-c', PROBE.format(before=before)],
        cwd=REPO,
        env={**clean, **env},
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    return done.stdout.strip()


def test_the_import_sets_the_spin_count_before_torch_loads() -> None:
    assert _probe() == 'None 10000 True'


@pytest.mark.parametrize(
    ('env', 'expected'),
    [
        ({'OMP_WAIT_POLICY': 'PASSIVE'}, 'PASSIVE None False'),
        ({'GOMP_SPINCOUNT': '100'}, 'None 100 False'),
    ],
)
def test_a_users_policy_in_the_environment_wins(env, expected) -> None:
    assert _probe(**env) == expected


def test_a_process_that_loaded_torch_first_keeps_its_policy() -> None:
    # set now it would describe a policy libgomp never read
    assert _probe(before='import torch') == 'None None False'
