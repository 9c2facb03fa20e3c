"""ament_python package tse_ident: pip-installable and colcon-buildable."""
from setuptools import find_packages, setup

package_name = 'tse_ident'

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
    description='System identification toolbox: excitation design, ARX/ARMAX/OE/BJ estimation, validation and model files.',
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [
            'tse-ident = tse_ident.cli:main',
            'excitation_node = tse_ident.excitation_node:main'
        ],
        'tse.commands': [
            'ident = tse_ident.cli:register'
        ],
    },
)
