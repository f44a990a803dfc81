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
    # Any valid domain (0-232, what Fast DDS's port mapping allows): tools/run.sh picks a random
    # one, and honours one the user exported.
    assert 0 <= int(os.environ['ROS_DOMAIN_ID']) <= 232


# -- packaging: setup.py, requirements.txt, constraints.txt and package.xml agree ------------------
REPO = pathlib.Path(__file__).resolve().parents[1]
# pip name -> the rosdep key package.xml uses for it
ROSDEP_KEYS = {
    'torch': 'python3-pytorch-pip',
    'numpy': 'python3-numpy',
    'numba': 'python3-numba',
    'scipy': 'python3-scipy',
    'scikit-image': 'python3-skimage',
    'opencv-python-headless': 'python3-opencv',
    'tqdm': 'python3-tqdm',
    'rosbags': 'python3-rosbags-pip',
    'mcap': 'python3-mcap-pip',
    'PyYAML': 'python3-yaml',
    'aedat': 'python3-aedat-pip',
    'h5py': 'python3-h5py',
    'matplotlib': 'python3-matplotlib',
}


def _setup_lists() -> tuple[list[str], dict[str, list[str]]]:
    import ast

    values = {}
    for node in ast.parse((REPO / 'setup.py').read_text()).body:
        if isinstance(node, ast.Assign) and isinstance(node.targets[0], ast.Name):
            if node.targets[0].id in ('INSTALL_REQUIRES', 'EXTRAS_REQUIRE'):
                values[node.targets[0].id] = ast.literal_eval(node.value)
    return values['INSTALL_REQUIRES'], values['EXTRAS_REQUIRE']


def _name(requirement: str) -> str:
    import re

    return re.split(r'[\[<>=!~ ;]', requirement.strip(), maxsplit=1)[0]


def _requirement_lines(path: pathlib.Path) -> list[str]:
    lines = (line.split('#')[0].strip() for line in path.read_text().splitlines())
    return [line for line in lines if line]


def test_the_dev_environment_installs_exactly_what_setup_py_declares() -> None:
    install, extras = _setup_lists()
    declared = [*install, *(r for group in extras.values() for r in group)]
    assert _requirement_lines(REPO / 'requirements.txt') == declared


def test_every_declared_requirement_is_pinned_in_the_constraints() -> None:
    install, extras = _setup_lists()
    pinned = {_name(line): line for line in _requirement_lines(REPO / 'constraints.txt')}
    for requirement in [*install, *(r for group in extras.values() for r in group)]:
        assert '==' in pinned.get(_name(requirement), ''), f'{requirement} not pinned'


def test_package_xml_declares_every_runtime_dependency_and_the_legacy_message_packages_as_optional() -> (
    None
):
    import re
    import xml.etree.ElementTree as ET

    root = ET.parse(REPO / 'package.xml').getroot()
    plain = {e.text for e in root.findall('exec_depend') if e.get('condition') is None}
    optional = {e.text for e in root.findall('exec_depend') if e.get('condition') is not None}
    install, extras = _setup_lists()
    for requirement in [*install, *extras['ros'], *extras['train']]:
        assert ROSDEP_KEYS[_name(requirement)] in plain, requirement
    # Every ROS package the ROS side imports, found in its source.
    imported = set()
    for path in (REPO / 'deblursr_ros').rglob('*.py'):
        imported |= set(re.findall(r'^\s*(?:from|import) (\w+)', path.read_text(), re.M))
    ros = {
        name
        for name in imported
        if name.endswith('_msgs')
        or name.endswith('_interfaces')
        or name.startswith(('rcl', 'ament'))
    }
    only_when_asked = {'dvs_msgs', 'event_array_msgs'}  # one event_msg_type each
    assert ros - only_when_asked <= plain, sorted(ros - only_when_asked - plain)
    assert only_when_asked <= ros and optional == only_when_asked and not only_when_asked & plain
    assert root.findtext('license') == 'Apache-2.0' and (REPO / 'LICENSE').is_file()
    assert 'Apache License' in (REPO / 'LICENSE').read_text()[:200]


def test_setup_py_is_not_zip_safe_the_models_load_from_the_package_folder() -> None:
    text = (REPO / 'setup.py').read_text()
    assert 'zip_safe' not in text and "'models/*.pt'" in text
