"""Launch deblur_node for a camera driver: `ros2 launch deblursr_ros deblur.launch.py
camera:=/event_camera`.

The node's private topics are remapped onto the driver's: `<camera>/events`, `<camera>/image_raw`,
`<camera>/camera_info` and `<camera>/exposure` (libcaer_driver and rpg_dvs_ros names). Parameters
come from config/deblur_node.yaml; `model`, `device`, `event_qos`, `event_msg_type`, `image_qos`
and `event_clock` can be overridden here.
"""

from __future__ import annotations

import os

from ament_index_python.packages import get_package_share_directory
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from launch import LaunchDescription


def generate_launch_description() -> LaunchDescription:
    params_file = os.path.join(
        get_package_share_directory('deblursr_ros'), 'config', 'deblur_node.yaml'
    )
    camera = LaunchConfiguration('camera')
    arguments = [
        DeclareLaunchArgument(
            'camera',
            default_value='/event_camera',
            description='namespace of the camera driver topics',
        ),
        DeclareLaunchArgument(
            'params_file', default_value=params_file, description='parameter file of deblur_node'
        ),
        DeclareLaunchArgument(
            'model', default_value='fast', description='fast, default, edi or a checkpoint path'
        ),
        DeclareLaunchArgument('device', default_value='cpu', description='cpu, cuda or cuda:N'),
        DeclareLaunchArgument(
            'event_qos',
            default_value='best_effort',
            description='best_effort (metavision_driver) or reliable (libcaer_driver)',
        ),
        DeclareLaunchArgument(
            'event_msg_type',
            default_value='event_packet',
            description='event_packet (event_camera_msgs), event_array (legacy event_array_msgs) '
            'or dvs (dvs_msgs)',
        ),
        DeclareLaunchArgument(
            'image_qos',
            default_value='reliable',
            description='reliable (camera drivers) or best_effort (a best-effort frame publisher)',
        ),
        DeclareLaunchArgument(
            'event_clock',
            default_value='auto',
            description='auto, sensor (the decoded event times) or header (the packet stamps)',
        ),
    ]
    node = Node(
        package='deblursr_ros',
        executable='deblur_node',
        name='deblur_node',
        output='screen',
        emulate_tty=True,
        parameters=[
            LaunchConfiguration('params_file'),
            {
                'model': LaunchConfiguration('model'),
                'device': LaunchConfiguration('device'),
                'event_qos': LaunchConfiguration('event_qos'),
                'event_msg_type': LaunchConfiguration('event_msg_type'),
                'image_qos': LaunchConfiguration('image_qos'),
                'event_clock': LaunchConfiguration('event_clock'),
            },
        ],
        remappings=[
            ('~/events', [camera, '/events']),
            ('~/image_raw', [camera, '/image_raw']),
            ('~/camera_info', [camera, '/camera_info']),
            ('~/exposure', [camera, '/exposure']),
        ],
    )
    return LaunchDescription([*arguments, node])
