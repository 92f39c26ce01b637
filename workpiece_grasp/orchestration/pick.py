"""Planning one pick, carry, place and weld from a grasp pose (the orchestration's motion).

The part is placed the way it lay: turned about the vertical only, so that the grasp point
lands on the jig's place point and the grasp's x axis (the plane's longest extent) lies along
the jig's x; the welding arm then runs its torch along the placed plane's edge on the jig's
-y side. The cell's geometry comes from ``config/cell.yaml``.
"""
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from workpiece_grasp.core.geometry import invert_transform, make_transform, transform_points
from workpiece_grasp.core.kinematics import ArmKinematics
from workpiece_grasp.core.motion import (Waypoint, carry_waypoints, grasp_waypoints,
                                         place_waypoints, plan_joint_path, torch_waypoints)

__all__ = ['CellGeometry', 'PickPlan', 'plan_pick', 'plan_weld', 'placement_transform',
           'pose_error']


def _yaw(deg_or_rad) -> np.ndarray:
    c, s = np.cos(deg_or_rad), np.sin(deg_or_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@dataclass
class CellGeometry:
    """Kinematics and fixtures of the cell (``config/cell.yaml``)."""

    cfg: dict
    carry: ArmKinematics
    weld: ArmKinematics
    T_tool0_lip: np.ndarray
    T_tool0_torch: np.ndarray

    @classmethod
    def load(cls, path) -> 'CellGeometry':
        """Read ``config/cell.yaml`` (or a real cell's equivalent)."""
        cfg = yaml.safe_load(Path(path).read_text())
        arms = {}
        for arm in ('carry_arm', 'welding_arm'):
            base = cfg[arm]['base']
            arms[arm] = ArmKinematics(make_transform(_yaw(base.get('yaw', 0.0)),
                                                     base['position']),
                                      prefix=cfg[arm]['joint_prefix'])
        lip = make_transform(None, [0.0, 0.0, cfg['carry_arm']['cup_length']])
        torch = cfg['welding_arm']['torch']
        c, s = np.cos(torch['tilt']), np.sin(torch['tilt'])
        R = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
        T_torch = make_transform(R, R @ np.array([0.0, 0.0, torch['length']]))
        return cls(cfg, arms['carry_arm'], arms['welding_arm'], lip, T_torch)

    @property
    def home(self) -> dict:
        """Home joints of each arm (6,), rad."""
        return {arm: np.asarray(self.cfg[arm]['home'], float)
                for arm in ('carry_arm', 'welding_arm')}

    def obstacles(self) -> np.ndarray:
        """(B, 2, 3) boxes the tools must keep out of: the table top and the jig."""
        j = self.cfg['jig']
        half = np.asarray(j['size'][:2]) / 2
        c = np.asarray(j['position'][:2])
        table = [[-2.0, -2.0, -1.0], [2.0, 2.0, 0.0]]
        jig = [[*(c - half), 0.0], [*(c + half), j['size'][2]]]
        return np.array([table, jig])


@dataclass
class PickPlan:
    """The carry arm's three trajectories (to the grasp; lift, carry and place; retreat home),
    the rigid motion the part should make (``T_shift``: world, pick pose to jig pose) and the
    seam the welding arm follows (world polyline, m)."""

    approach: object
    transfer: object
    retreat: object
    T_shift: np.ndarray
    seam: np.ndarray

    @property
    def duration(self) -> float:
        """Seconds of arm motion (all three trajectories)."""
        return self.approach.duration + self.transfer.duration + self.retreat.duration


def placement_transform(geom: CellGeometry, T_world_grasp, centre=None) -> np.ndarray:
    """World transform taking the part from where it lies to its jig pose: a turn about the
    vertical through the grasp point (grasp x along the jig's x) and a shift that puts
    ``centre`` (world, default the grasp point: e.g. the grasped plane's centroid, so that the
    part lies centred on the jig) over the jig's place point, raised by the jig's height."""
    T_g = np.asarray(T_world_grasp, float)
    j = geom.cfg['jig']
    x = T_g[:3, 0].copy()
    x[2] = 0.0
    if np.linalg.norm(x) < 1e-6:  # a vertical grasp x axis: use y instead
        x = T_g[:3, 1].copy()
        x[2] = 0.0
    yaw_now = np.arctan2(x[1], x[0])
    dyaw = j.get('yaw', 0.0) - yaw_now
    # x and -x are the same extent: turn by the smaller angle.
    dyaw = (dyaw + np.pi / 2) % np.pi - np.pi / 2
    R = _yaw(dyaw)
    place = np.asarray(j['position'][:2], float) + _yaw(j.get('yaw', 0.0))[:2, :2] @ \
        np.asarray(j.get('place_offset', [0.0, 0.0]), float)
    p = T_g[:3, 3]
    c = p if centre is None else np.asarray(centre, float)
    turned = R @ (c - p) + p   # where the centre is after the turn about the grasp point
    shift = np.array([place[0] - turned[0], place[1] - turned[1], j['size'][2]])
    return make_transform(None, shift) @ make_transform(None, p) @ make_transform(R) \
        @ make_transform(None, -p)


def _seam(T_shift, plane_points, T_world_grasp) -> np.ndarray:
    """The placed plane's edge on its -y side (jig frame): a straight seam from its least to
    its largest x, on the surface, as 2 points (world)."""
    placed = transform_points(T_shift, plane_points)
    T_g = T_shift @ T_world_grasp
    local = transform_points(invert_transform(T_g), placed)
    y_edge = np.percentile(local[:, 1], 2)
    x0, x1 = np.percentile(local[:, 0], 5), np.percentile(local[:, 0], 95)
    seam_local = np.array([[x0, y_edge, 0.0], [x1, y_edge, 0.0]])
    return transform_points(T_g, seam_local)


def plan_pick(geom: CellGeometry, q_now, T_world_grasp, plane_points) -> PickPlan:
    """Plan the carry arm from ``q_now`` (6,) through pre-grasp, grasp (contact), lift,
    carry at the safe height, place on the jig (contact) and back home. ``plane_points``
    (N, 3, world): the grasped plane's points, whose extent the held part sweeps (kept out of
    the table and the jig) and whose edge is the seam. Raises MotionError if unreachable."""
    m = geom.cfg['motion']
    kin = geom.carry
    T_world_grasp = np.asarray(T_world_grasp, float)
    wps = grasp_waypoints(T_world_grasp, geom.T_tool0_lip, approach=m['approach'],
                          lift=m['lift'], R_reference=kin.fk(q_now)[:3, :3])
    opts = dict(speed_scale=m['speed_scale'], linear_speed=m['linear_speed'],
                obstacles=geom.obstacles())
    lip = geom.T_tool0_lip[:3, 3]
    approach = plan_joint_path(kin, q_now, wps.waypoints()[:2], tool_points=lip[None], **opts)
    T_shift = placement_transform(geom, T_world_grasp, centre=plane_points.mean(axis=0))
    T_tool0_place = T_shift @ wps.grasp
    T_tool0_place[2, 3] += m.get('place_clearance', 0.0)
    # The held part's extent in tool0 (the plane's points, a few, through the grasp).
    sample = plane_points[np.linspace(0, len(plane_points) - 1, min(60, len(plane_points)))
                          .astype(int)]
    held = transform_points(invert_transform(wps.grasp), sample)
    # The part sits on what it is carried over only at the very end: lift it clear first.
    held_points = np.vstack([lip[None], held])
    transfer_wps = [Waypoint(wps.lift, linear=True, contact=True, label='lift')]
    transfer_wps += carry_waypoints(wps.lift, T_tool0_place, m['safe_z'])
    transfer_wps += place_waypoints(T_tool0_place, approach=m['place_approach'])[:2]
    loaded = dict(opts, obstacles=opts['obstacles'][:1], speed_scale=m['carry_speed_scale'],
                  linear_speed=m['carry_linear_speed'])
    transfer = plan_joint_path(kin, approach.positions[-1], transfer_wps,
                               tool_points=held_points, **loaded)
    retreat_start = transfer.positions[-1]
    above = T_tool0_place.copy()
    above[2, 3] += m['place_approach']
    retreat = plan_joint_path(kin, retreat_start,
                              [Waypoint(above, linear=True, contact=True, label='retreat'),
                               Waypoint(None, joints=geom.home['carry_arm'], label='home')],
                              tool_points=lip[None], **opts)
    return PickPlan(approach, transfer, retreat, T_shift,
                    _seam(T_shift, plane_points, T_world_grasp))


def plan_weld(geom: CellGeometry, q_now, seam) -> object:
    """The welding arm's path from ``q_now`` along ``seam`` (world polyline on the placed part)
    and back home: torch tip on the seam, tilted as mounted. Raises MotionError."""
    m = geom.cfg['motion']
    kin = ArmKinematics(geom.weld.T_world_base, prefix=geom.weld.prefix,
                        T_tip_tcp=geom.T_tool0_torch)
    wps = torch_waypoints(np.asarray(seam, float))
    home = Waypoint(None, joints=geom.home['welding_arm'], label='home')
    return plan_joint_path(kin, q_now, wps + [home], speed_scale=m['speed_scale'],
                           linear_speed=m['linear_speed'])


def pose_error(T_actual, T_goal) -> tuple:
    """(position error m, rotation error deg) between two poses."""
    d = float(np.linalg.norm(np.asarray(T_actual)[:3, 3] - np.asarray(T_goal)[:3, 3]))
    R = np.asarray(T_actual)[:3, :3].T @ np.asarray(T_goal)[:3, :3]
    angle = float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1.0, 1.0))))
    return d, angle
