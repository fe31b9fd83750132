from setuptools import find_packages, setup

package_name = 'fleet_bringup'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    package_data={package_name: ['py.typed']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/launch', ['launch/fleet.launch.py']),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='fleet',
    maintainer_email='fleet@example.com',
    description='Lockstep clock, recorder, node container and launch file of the fleet.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'lockstep = fleet_bringup.lockstep:main',
            'fleet_clock = fleet_bringup.fleet_clock:main',
            'recorder = fleet_bringup.recorder:main',
            'container = fleet_bringup.container:main',
            'play = fleet_bringup.player:main',
            'monitor = fleet_bringup.monitor:main',
        ],
    },
)
