from setuptools import find_packages, setup

package_name = 'vessel_sim'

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
    description='Plant node: integrates eq. (1) of one follower under the applied tau and publishes eta, vbar and v.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'vessel_sim = vessel_sim.node:main',
            'plant_adapter = vessel_sim.adapter:main'
        ],
    },
)
