"""The package's executables, declared once: setup.py installs them as console scripts (colcon puts them in
lib/deblursr_ros via setup.cfg) and tools/install_package.sh writes the same wrappers into a venv prefix."""

CONSOLE_SCRIPTS = [
    'deblur_node = deblursr_ros.node:main',
    'bag_replay = deblursr_ros.tools.bag_replay:main',
    'deblur_bag = deblursr_ros.tools.offline:main',
    'aedat_to_bag = deblursr_ros.tools.aedat_to_bag:main',
    'deblursr = deblursr_core.cli:main',
]
