"""The set-up gives the layout `ros2 run deblursr_ros <exe>` needs (checked without the ros2 CLI)."""

from __future__ import annotations

import os
import pathlib

import pytest

from setup_entry_points import CONSOLE_SCRIPTS


def test_every_console_script_is_installed_in_the_ament_lib_dir() -> None:
    ament_index = pytest.importorskip('ament_index_python.packages')
    prefix = pathlib.Path(ament_index.get_package_prefix('deblursr_ros'))
    for spec in CONSOLE_SCRIPTS:
        name = spec.split('=')[0].strip()
        exe = prefix / 'lib' / 'deblursr_ros' / name
        assert exe.is_file(), f'{exe} missing: run tools/setup_env.sh'
        assert os.access(exe, os.X_OK)


def test_dds_discovery_is_kept_on_this_machine() -> None:
    assert os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE') == 'LOCALHOST'
    assert 'ROS_LOCALHOST_ONLY' not in os.environ
    assert 1 <= int(os.environ['ROS_DOMAIN_ID']) <= 101
