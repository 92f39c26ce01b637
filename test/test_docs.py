"""The documentation that is generated from code is up to date."""
from pathlib import Path
import subprocess
import sys

ROOT = Path(__file__).resolve().parents[1]


def test_parameter_docs_are_current(ros_domain):
    result = subprocess.run([sys.executable, str(ROOT / 'scripts' / 'parameter_docs.py'),
                             '--check'], capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-3000:]


def test_readme_names_every_topic_and_service():
    readme = (ROOT / 'README.md').read_text()
    for name in ['joint_states', 'camera/image_raw', 'camera/camera_info', 'suction/state',
                 'camera/trigger', 'projector/enable', 'suction/enable', 'sim/reset',
                 'carry_arm/joint_trajectory', 'welding_arm/joint_trajectory',
                 'capture/ambient', 'capture/stripes', 'capture/camera_info',
                 'capture/camera_pose', 'workpiece/roi', 'segmentation/mask',
                 'segmentation/overlay', 'workpiece/points', 'grasp/pose', 'grasp/candidates',
                 'grasp/markers', '`capture`']:
        assert name in readme, name
