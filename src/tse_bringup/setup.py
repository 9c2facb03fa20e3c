"""ament_python package tse_bringup: pip-installable and colcon-buildable."""
from glob import glob

from setuptools import find_packages, setup

package_name = 'tse_bringup'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    package_data={package_name: ['config/*.xml', 'config/*.yaml', 'graphs/*.yaml', 'scenarios/*.yaml']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/start', glob('start/*.py')),
    ],
    install_requires=['setuptools'],
    zip_safe=False,
    maintainer='TSE APC team',
    maintainer_email='tse-apc@example.org',
    description='Loopback DDS profile, node plumbing (parameters, diagnostics), start scripts, rosbag2 recorder and the tse command line for the twin screw extruder graph.',
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [
            'recorder_node = tse_bringup.recorder_node:main',
            'tse = tse_bringup.cli:main'
        ],
        'tse.commands': [
            'up = tse_bringup.cli_graph:register_up',
            'graphs = tse_bringup.cli_graph:register_graphs',
            'graph-diagram = tse_bringup.cli_graph:register_graph_diagram',
            'record = tse_bringup.cli_bag:register_record',
            'export = tse_bringup.cli_bag:register_export',
            'recover = tse_bringup.cli_bag:register_recover',
            'bag-info = tse_bringup.cli_bag:register_bag_info',
            'scenario = tse_bringup.cli_scenario:register'
        ],
    },
)
