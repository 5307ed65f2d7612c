"""ament_python package riemannian_planner (see package.xml; test/test_packaging.py keeps the
two in agreement)."""
import os

from setuptools import find_packages, setup

package_name = 'riemannian_planner'


def tree(folder):
    """(install dir, [files]) pairs for every folder below ``folder``, into share/<pkg>."""
    pairs = []
    for dirpath, _, filenames in os.walk(folder):
        files = [os.path.join(dirpath, f) for f in sorted(filenames)]
        if files:
            pairs.append((os.path.join('share', package_name, dirpath), files))
    return sorted(pairs)


setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*', 'bench']),
    package_data={'riemannian_planner.compiled': ['*.c']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        *tree('config'),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='riemannian_planner maintainers',
    maintainer_email='maintainers@riemannian-planner.dev',
    description='Optimal trajectories from the Pontryagin optimal spline equation; ROS 2 node.',
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [
            'riemannian_planner_node = riemannian_planner.ros.node:main',
            'riemannian-plan = riemannian_planner.cli:main',
            'riemannian-plan-client = riemannian_planner.ros.client:main',
            'riemannian-replay = riemannian_planner.ros.replay:main',
            'riemannian-batch = riemannian_planner.ros.batch:main',
            'riemannian-figures = riemannian_planner.figures:main',
            'riemannian-warm-cache = riemannian_planner.warm_cache:main',
        ],
    },
)
