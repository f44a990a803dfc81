from glob import glob

from setuptools import find_packages, setup

from setup_entry_points import CONSOLE_SCRIPTS

package_name = 'deblursr_ros'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(include=['deblursr_core', 'deblursr_core.*', 'deblursr_ros', 'deblursr_ros.*']),
    package_data={'deblursr_core': ['models/*.pt', 'models/*.md']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/launch', glob('launch/*.py')),
        ('share/' + package_name + '/config', glob('config/*.yaml')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='DeblurSR developers',
    maintainer_email='dev@deblursr.local',
    description='Event-based motion deblurring (DeblurSR, AAAI 2024) as a PyTorch library and a ROS 2 node',
    license='Apache-2.0',
    entry_points={'console_scripts': CONSOLE_SCRIPTS},
)
