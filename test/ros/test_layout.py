"""The repository is an ament_python package: `ros2 run deblursr_ros deblur_node` and `ros2 launch
deblursr_ros deblur.launch.py` work after colcon build (checked with ament_index_python, as the
ros2 CLI is not installable here), and the launch file, the parameter YAML and the docs agree with
the node's parameters.
"""

from __future__ import annotations

import ast
import configparser
import os
import pathlib
import xml.etree.ElementTree as ET

import pytest
import yaml

from deblursr_ros.params import param_specs, render_markdown_table

REPO = pathlib.Path(__file__).resolve().parents[2]
LAUNCH = REPO / 'launch' / 'deblur.launch.py'
PARAMS_YAML = REPO / 'config' / 'deblur_node.yaml'


def test_the_ament_index_finds_the_package_and_its_deblur_node_executable() -> None:
    packages = pytest.importorskip('ament_index_python.packages')
    prefix = pathlib.Path(packages.get_package_prefix('deblursr_ros'))
    exe = prefix / 'lib' / 'deblursr_ros' / 'deblur_node'
    assert exe.is_file() and os.access(exe, os.X_OK)
    share = pathlib.Path(packages.get_package_share_directory('deblursr_ros'))
    assert (share / 'package.xml').is_file()
    assert (
        prefix / 'share' / 'ament_index' / 'resource_index' / 'packages' / 'deblursr_ros'
    ).is_file()


def test_the_installed_launch_and_parameter_files_are_the_repository_ones() -> None:
    packages = pytest.importorskip('ament_index_python.packages')
    share = pathlib.Path(packages.get_package_share_directory('deblursr_ros'))
    for source in (LAUNCH, PARAMS_YAML):
        installed = share / source.parent.name / source.name
        assert installed.is_file(), f'{installed} missing: run tools/install_package.sh .venv'
        assert installed.read_text() == source.read_text(), (
            f'{installed} is stale: rerun tools/install_package.sh'
        )


def test_package_xml_is_format_3_ament_python_with_the_runtime_dependencies() -> None:
    root = ET.parse(REPO / 'package.xml').getroot()
    assert root.get('format') == '3' and root.findtext('name') == 'deblursr_ros'
    assert root.find('export/build_type').text == 'ament_python'
    depends = {e.text for e in root.findall('exec_depend')}
    assert {
        'rclpy',
        'std_msgs',
        'sensor_msgs',
        'diagnostic_msgs',
        'event_camera_msgs',
        'dvs_msgs',
        'launch_ros',
    } <= depends
    assert (REPO / 'resource' / 'deblursr_ros').is_file()


def test_setup_cfg_puts_the_console_scripts_where_ros2_run_looks() -> None:
    cfg = configparser.ConfigParser()
    cfg.read(REPO / 'setup.cfg')
    assert cfg['install']['install_scripts'] == '$base/lib/deblursr_ros'
    assert cfg['develop']['script_dir'] == '$base/lib/deblursr_ros'


def test_the_launch_file_parses_and_starts_deblur_node_with_its_topics_remapped() -> None:
    tree = ast.parse(LAUNCH.read_text())
    functions = {n.name for n in tree.body if isinstance(n, ast.FunctionDef)}
    assert 'generate_launch_description' in functions
    nodes = [
        n
        for n in ast.walk(tree)
        if isinstance(n, ast.Call) and getattr(n.func, 'id', '') == 'Node'
    ]
    assert len(nodes) == 1
    kwargs = {k.arg: k.value for k in nodes[0].keywords}
    assert ast.literal_eval(kwargs['package']) == 'deblursr_ros'
    assert ast.literal_eval(kwargs['executable']) == 'deblur_node'
    remapped = {ast.literal_eval(pair.elts[0]) for pair in kwargs['remappings'].elts}
    assert remapped == {'~/events', '~/image_raw', '~/camera_info', '~/exposure'}
    assert 'deblur_node.yaml' in LAUNCH.read_text()


def test_the_parameter_yaml_lists_every_parameter_at_its_default() -> None:
    loaded = yaml.safe_load(PARAMS_YAML.read_text())['/**']['ros__parameters']
    # arrays (the homography) are tuples in NodeParams, YAML lists in the file
    defaults = {s.name: list(s.default) if s.is_array else s.default for s in param_specs()}
    assert loaded == defaults
    for spec in param_specs():  # ROS types are strict: 1.0, not 1, for a double
        values = loaded[spec.name] if spec.is_array else [loaded[spec.name]]
        expected = float if spec.is_array else type(spec.default)
        assert all(type(v) is expected for v in values), spec.name


def test_the_node_doc_shows_the_current_parameter_table() -> None:
    text = (REPO / 'docs' / 'NODE.md').read_text()
    table = text.split('<!-- params:begin -->\n')[1].split('<!-- params:end -->')[0]
    assert table == render_markdown_table(), 'regenerate the table with render_markdown_table()'
