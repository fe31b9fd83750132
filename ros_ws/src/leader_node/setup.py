from setuptools import find_packages, setup

package_name = 'leader_node'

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
    description='Leader node: publishes p0 and p0_dot at each control step.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'leader_node = leader_node.node:main'
        ],
    },
)
