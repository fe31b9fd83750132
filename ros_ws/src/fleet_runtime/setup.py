from setuptools import find_packages, setup

package_name = 'fleet_runtime'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    package_data={package_name: ['py.typed']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='fleet',
    maintainer_email='fleet@example.com',
    description="The run's own nodes: lockstep and free-running fleet clocks, recorder, graph monitor, live view, "
                "bag player, and the container that hosts several nodes in one process.",
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'lockstep = fleet_runtime.lockstep:main',
            'fleet_clock = fleet_runtime.fleet_clock:main',
            'recorder = fleet_runtime.recorder:main',
            'container = fleet_runtime.container:main',
            'play = fleet_runtime.player:main',
            'monitor = fleet_runtime.graph_monitor:main',
            'live_view = fleet_runtime.live_view:main',
        ],
    },
)
