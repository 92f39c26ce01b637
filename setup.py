"""Packaging for workpiece_grasp: an ament_python package (colcon) that pip installs too."""
import re
from glob import glob
from pathlib import Path

from setuptools import find_packages, setup

PACKAGE = 'workpiece_grasp'
HERE = Path(__file__).resolve().parent
# One version, read from package.xml, so that the two never disagree.
VERSION = re.search(r'<version>([^<]+)</version>', (HERE / 'package.xml').read_text()).group(1)

NODES = ['sim_node', 'capture_node', 'segmentation_node', 'cloud_node', 'grasp_node']
NODE_MODULES = {
    'sim_node': 'workpiece_grasp_sim.sim_node',
    'capture_node': 'workpiece_grasp.nodes.capture_node',
    'segmentation_node': 'workpiece_grasp.nodes.segmentation_node',
    'cloud_node': 'workpiece_grasp.nodes.cloud_node',
    'grasp_node': 'workpiece_grasp.nodes.grasp_node',
}

setup(
    name=PACKAGE,
    version=VERSION,
    # The sim lives in the folder sim/ but is installed as `workpiece_grasp_sim`, so that no
    # global module named `sim` exists (DESIGN.md).
    packages=find_packages(include=['workpiece_grasp', 'workpiece_grasp.*'])
    + ['workpiece_grasp_sim'],
    package_dir={'workpiece_grasp_sim': 'sim'},
    package_data={'workpiece_grasp_sim': ['assets/*'], 'workpiece_grasp': ['nodes/*.xml']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE]),
        ('share/' + PACKAGE, ['package.xml']),
        ('share/' + PACKAGE + '/config', sorted(glob('config/*.yaml'))),
        ('share/' + PACKAGE + '/sim/assets', sorted(glob('sim/assets/*'))),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='workpiece_grasp developers',
    maintainer_email='dev@workpiece-grasp.invalid',
    description='Optimal suction-cup grasping of planar workpieces (ROS 2 Jazzy).',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [f'{node} = {module}:main' for node, module in NODE_MODULES.items()]
        + ['workpiece-grasp = workpiece_grasp.cli:main'],
    },
)
