from setuptools import find_packages, setup

package_name = 'fleet_api'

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
    description='The Python API of the fleet: scenarios in code, simulate, run, load_run, study, with results of '
                'one shape from every mode and requirements checked on each.',
    license='Apache-2.0',
    entry_points={'console_scripts': []},
)
