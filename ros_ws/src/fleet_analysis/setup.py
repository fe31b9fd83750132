from setuptools import find_packages, setup

package_name = 'fleet_analysis'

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
    description='Offline analysis of fleet runs from their bags: time series, invariant checks, figures, report. No rclpy.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'check = fleet_analysis.cli:main',
            'report = fleet_analysis.report:main',
            'study = fleet_analysis.study_cli:main',
        ],
    },
)
