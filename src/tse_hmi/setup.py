"""ament_python package tse_hmi: pip-installable and colcon-buildable."""
from setuptools import find_packages, setup

package_name = 'tse_hmi'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    package_data={package_name: ['static/*.html', 'static/*.js', 'static/*.css',
                                 'static/vendor/uplot/*']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
    ],
    install_requires=['setuptools'],
    zip_safe=False,
    maintainer='TSE APC team',
    maintainer_email='tse-apc@example.org',
    description='Operator station: a web HMI for the twin screw extruder line.',
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [
            'hmi_node = tse_hmi.hmi_node:main',
            'tse-hmi-user = tse_hmi.user_cli:main',
        ],
        'tse.commands': [
            'hmi = tse_hmi.cli:register_hmi',
            'hmi-user = tse_hmi.cli:register_hmi_user',
        ],
    },
)
