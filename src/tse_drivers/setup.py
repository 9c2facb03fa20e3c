"""ament_python package tse_drivers: pip-installable and colcon-buildable."""
from setuptools import find_packages, setup

package_name = 'tse_drivers'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    package_data={package_name: ['config/*.yaml', 'scenarios/*.yaml']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
    ],
    install_requires=['setuptools'],
    zip_safe=False,
    maintainer='TSE APC team',
    maintainer_email='tse-apc@example.org',
    description='Field bridges: OPC UA to the extruder PLC and Modbus RTU/TCP to the loss-in-weight feeder.',
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [
            'plc_bridge_node = tse_drivers.plc_bridge_node:main',
            'feeder_bridge_node = tse_drivers.feeder_bridge_node:main',
            'command_source_node = tse_drivers.command_source_node:main'
        ],
        'tse.commands': [
            
        ],
    },
)
