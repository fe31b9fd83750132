from setuptools import find_packages, setup

package_name = 'quantizer_node'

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
    description='Quantizer node: publishes q(eta), q(vbar) of one follower; owns the hysteresis memory.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'quantizer_node = quantizer_node.node:main'
        ],
    },
)
