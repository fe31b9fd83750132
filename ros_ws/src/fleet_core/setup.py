from setuptools import find_packages, setup

package_name = 'fleet_core'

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
    description='Pure-Python core: vessel model, graph, quantizers, controller (20)-(26), scenarios, in-process simulator. No ROS import.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            
        ],
    },
)
