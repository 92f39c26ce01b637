"""URDF of the cell's arms: example-robot-data's UR5 with the tools of this cell added.

The carry arm gets the suction cup, the eye-in-hand camera (its REP 103 optical frame is the
link ``camera_optical_frame``) and the stripe projector (link ``projector_frame``); the welding
arm gets a torch (link ``torch_tip``). The tools hang off ``tool0`` by fixed joints, so Pinocchio
and PyBullet read the very same file. ``package://`` mesh paths are made absolute because
PyBullet has no ROS package resolver.
"""
from pathlib import Path
import tempfile

import numpy as np
import yaml

from workpiece_grasp.core.kinematics import robots_share_dir, ur5_urdf_path

__all__ = ['load_cell_config', 'carry_tool_transforms', 'write_arm_urdfs', 'rpy_matrix']

ASSETS = Path(__file__).resolve().parent / 'assets'


def load_cell_config(path=None) -> dict:
    """The cell geometry (``sim/assets/cell.yaml``) as a dict."""
    with open(path or ASSETS / 'cell.yaml') as f:
        return yaml.safe_load(f)


def rpy_matrix(r, p, y) -> np.ndarray:
    """3 x 3 rotation of URDF roll-pitch-yaw (fixed axes x, then y, then z)."""
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    Rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    Ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    Rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


def _rpy_of(R) -> tuple:
    p = -np.arcsin(np.clip(R[2, 0], -1, 1))
    return float(np.arctan2(R[2, 1], R[2, 2])), float(p), float(np.arctan2(R[1, 0], R[0, 0]))


def carry_tool_transforms(cfg) -> dict:
    """The carry arm's tool frames in tool0 (4 x 4): ``cup_lip``, ``camera_optical_frame``,
    ``projector_frame`` — the sim's ground truth for hand-eye and light planes."""
    arm = cfg['carry_arm']
    cam = arm['camera']
    T_cam = np.eye(4)
    T_cam[:3, :3] = rpy_matrix(*cam['rpy'])
    T_cam[:3, 3] = cam['position']
    proj = arm['projector']
    # The projector sits `baseline` along camera x and is turned about camera y so that its
    # axis crosses the camera axis at `converge_distance`.
    angle = -np.arctan2(proj['baseline'], proj['converge_distance'])
    T_cam_proj = np.eye(4)
    T_cam_proj[:3, :3] = rpy_matrix(0.0, angle, 0.0)
    T_cam_proj[:3, 3] = [proj['baseline'], 0.0, 0.0]
    T_lip = np.eye(4)
    T_lip[2, 3] = arm['suction_cup']['length']
    return {'cup_lip': T_lip, 'camera_optical_frame': T_cam,
            'projector_frame': T_cam @ T_cam_proj}


def _fixed(name, parent, T, visual='', mass=0.0) -> str:
    r, p, y = _rpy_of(T[:3, :3])
    x, yy, z = T[:3, 3]
    # Every link states its inertia (a massless frame gets zero), so that no importer guesses.
    inertial = (f'<inertial><mass value="{mass}"/><inertia ixx="{1e-5 if mass else 0}" ixy="0" '
                f'ixz="0" iyy="{1e-5 if mass else 0}" iyz="0" izz="{1e-5 if mass else 0}"/>'
                '</inertial>')
    return (f'  <link name="{name}">{visual}{inertial}</link>\n'
            f'  <joint name="{name}_joint" type="fixed"><parent link="{parent}"/>'
            f'<child link="{name}"/><origin xyz="{x:.9f} {yy:.9f} {z:.9f}" '
            f'rpy="{r:.12f} {p:.12f} {y:.12f}"/></joint>\n')


def _cylinder(radius, length, z0, rgba) -> str:
    return (f'<visual><origin xyz="0 0 {z0 + length / 2:.6f}"/><geometry><cylinder '
            f'radius="{radius}" length="{length}"/></geometry><material name="m{radius}">'
            f'<color rgba="{rgba}"/></material></visual>')


def _box(size, xyz, rgba) -> str:
    return (f'<visual><origin xyz="{xyz[0]} {xyz[1]} {xyz[2]}"/><geometry><box size="'
            f'{size[0]} {size[1]} {size[2]}"/></geometry><material name="b{size[0]}">'
            f'<color rgba="{rgba}"/></material></visual>')


def _arm_urdf(extra: str) -> str:
    text = ur5_urdf_path().read_text()
    share = robots_share_dir()
    text = text.replace('package://example-robot-data/', f'{share}/example-robot-data/')
    return text.replace('</robot>', extra + '</robot>')


def write_arm_urdfs(cfg, folder=None) -> dict:
    """Write ``carry_arm.urdf`` and ``welding_arm.urdf`` into ``folder`` (a new temporary one
    by default); returns ``{'carry_arm': path, 'welding_arm': path}``."""
    folder = Path(folder or tempfile.mkdtemp(prefix='workpiece_grasp_urdf_'))
    folder.mkdir(parents=True, exist_ok=True)
    frames = carry_tool_transforms(cfg)
    cup = cfg['carry_arm']['suction_cup']
    length = cup['length']
    # The cup body: a vacuum generator block, a stem and the rubber bellows with its lip.
    cup_visual = (_cylinder(0.022, 0.05, 0.0, '0.25 0.25 0.28 1')
                  + _cylinder(0.008, length - 0.08, 0.05, '0.6 0.6 0.62 1')
                  + _cylinder(cup['outer_radius'], 0.03, length - 0.03, '0.1 0.1 0.1 1'))
    carry = _fixed('suction_cup', 'tool0', np.eye(4), cup_visual, mass=0.3)
    carry += _fixed('cup_lip', 'tool0', frames['cup_lip'])
    cam_T = frames['camera_optical_frame']
    # Camera housing behind the optical centre (towards tool0), so it never occludes the view.
    carry += _fixed('camera_optical_frame', 'tool0', cam_T,
                    _box([0.035, 0.035, 0.05], [0, 0, -0.027], '0.15 0.15 0.18 1'))
    carry += _fixed('projector_frame', 'tool0', frames['projector_frame'],
                    _box([0.04, 0.03, 0.05], [0, 0, -0.027], '0.5 0.1 0.1 1'))
    torch = cfg['welding_arm']['torch']
    T_torch = np.eye(4)
    T_torch[:3, :3] = rpy_matrix(0.0, torch['tilt'], 0.0)
    T_torch[:3, 3] = T_torch[:3, :3] @ np.array([0, 0, torch['length']])
    weld = _fixed('torch', 'tool0', np.eye(4),
                  _cylinder(0.015, 0.05, 0.0, '0.3 0.2 0.1 1'), mass=0.5)
    weld += _fixed('torch_tip', 'tool0', T_torch,
                   _cylinder(0.006, torch['length'] - 0.05, -(torch['length'] - 0.05),
                             '0.7 0.5 0.2 1'))
    paths = {}
    for name, extra in (('carry_arm', carry), ('welding_arm', weld)):
        path = folder / f'{name}.urdf'
        path.write_text(_arm_urdf(extra))
        paths[name] = path
    return paths
