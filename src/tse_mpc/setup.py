"""ament_python package tse_mpc: pip-installable and colcon-buildable."""
from setuptools import find_packages, setup

package_name = 'tse_mpc'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    package_data={package_name: ['models/*.yaml', 'config/*.yaml', 'scenarios/*.yaml']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
    ],
    install_requires=['setuptools'],
    zip_safe=False,
    maintainer='TSE APC team',
    maintainer_email='tse-apc@example.org',
    description='EWMA filter, 2x2 MIMO MPC, PI baseline and fuzzy multimodel controllers for the twin screw extruder.',
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [
            'ewma_filter_node = tse_mpc.ewma_filter_node:main',
            'mpc_node = tse_mpc.mpc_node:main',
            'pi_node = tse_mpc.pi_node:main',
            'scheduler_node = tse_mpc.scheduler_node:main',
            'npi_node = tse_mpc.npi_node:main',
            'nmpc_node = tse_mpc.nmpc_node:main',
            'quality_controller_node = tse_mpc.quality_controller_node:main',
            'soft_sensor_node = tse_mpc.soft_sensor_node:main'
        ],
        'tse.commands': [
        ],
    },
)
