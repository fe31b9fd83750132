from setuptools import find_packages, setup

package_name = 'vessel_controller'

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
    description='Controller node: cooperative adaptive tracking law (20)-(26) of one follower from quantized states.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'vessel_controller = vessel_controller.node:main'
        ],
    },
)
