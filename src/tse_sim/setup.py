"""ament_python package tse_sim: pip-installable and colcon-buildable."""
from setuptools import find_packages, setup

package_name = 'tse_sim'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    package_data={package_name: ['profiles/*.yaml', 'config/*.yaml']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
    ],
    install_requires=['setuptools'],
    zip_safe=False,
    maintainer='TSE APC team',
    maintainer_email='tse-apc@example.org',
    description='Plant simulator of the ZSK-25 twin screw extruder (thesis grey-box models) and its ROS 2 node.',
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [
            'sim_node = tse_sim.sim_node:main',
            'virtual_devices_node = tse_sim.virtual_devices_node:main'
        ],
        'tse.commands': [
            
        ],
    },
)
