# Copyright 2026 rw_allocator maintainers
#
# Licensed under the Apache License, Version 2.0 (the "License");
# you may not use this file except in compliance with the License.
# You may obtain a copy of the License at
#
#     http://www.apache.org/licenses/LICENSE-2.0
#
# Unless required by applicable law or agreed to in writing, software
# distributed under the License is distributed on an "AS IS" BASIS,
# WITHOUT WARRANTIES OR CONDITIONS OF ANY KIND, either express or implied.
# See the License for the specific language governing permissions and
# limitations under the License.

from glob import glob

from setuptools import find_packages
from setuptools import setup

package_name = 'rw_allocator'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', glob('config/*.yaml')),
        ('share/' + package_name + '/hook', glob('hook/*')),
    ],
    install_requires=['setuptools', 'numpy', 'PyYAML', 'rosbags'],
    zip_safe=True,
    maintainer='rw_allocator maintainers',
    maintainer_email='maintainers@example.com',
    description='Reaction-wheel torque allocation: ROS 2 node around a ROS-free numpy core.',
    license='Apache-2.0',
    extras_require={
        # --plot, `rw-allocator demo` and `make run`; a plot without it is refused on one line
        'plot': ['matplotlib'],
        'test': ['pytest', 'scipy', 'hypothesis', 'mcap', 'mcap-ros2-support'],
        # `rw-allocator campaign` (rw_allocator/campaign/): pinned as in
        # requirements-campaign.txt; nothing else in the package imports them
        'campaign': ['dask[distributed]==2026.11.0', 'distributed==2026.11.0',
                     'pandas==3.1.2', 'pyarrow==27.0.0', 'bokeh==3.9.2'],
    },
    entry_points={
        'console_scripts': [
            'rw-allocator = rw_allocator.tools.cli.main:main',
            'allocator_node = rw_allocator.ros.allocator_node:main',
            'allocator_lifecycle_node = rw_allocator.ros.allocator_node:lifecycle_main',
            'sim_node = rw_allocator.ros.sim_node:main',
        ],
    },
)
