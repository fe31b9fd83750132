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
    description='Bringing up a run: run directory and parameter files from a scenario, process supervision, '
                'emulated hosts and faults, Fast DDS profiles, the launch file, and the run and simulate commands.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'run = fleet_bringup.run_cli:main',
            'simulate = fleet_bringup.simulate_cli:main',
        ],
    },
)
