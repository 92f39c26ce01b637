"""Motion of the cell's two arms: Cartesian tool targets for a suction pick and place and for a
weld along a seam, and timed joint paths through them (numpy, SI units: m, rad, s).

Frames follow ``geometry``: ``T_a_b`` maps frame ``b`` into ``a``; every pose is a 4 x 4
float64 array in ``world`` unless its name says otherwise. A grasp pose has +z along the
outward surface normal (the grasp node's output); the cup's lip frame has +z along the cup
axis, pointing out of the cup, so at the grasp the lip's z is the negative normal.

A path is a list of ``Waypoint`` (tool0 targets); ``plan_joint_path`` turns it into joint
positions with times: inverse kinematics seeded by the previous solution, straight Cartesian
lines (interpolated IK) where a waypoint asks for one, joint-space moves elsewhere, every
interval within the joint velocity limits and the path kept out of obstacle boxes (the table,
the jig) except on the segments that are meant to touch.
"""
from dataclasses import dataclass, field

import numpy as np

from .geometry import invert_transform, make_transform, quat_from_matrix, matrix_from_quat
from .kinematics import IKError, UR5_JOINTS

__all__ = ['Waypoint', 'GraspWaypoints', 'JointPath', 'MotionError', 'grasp_waypoints',
           'place_waypoints', 'place_pose', 'carry_waypoints', 'torch_waypoints',
           'plan_joint_path', 'spin_towards', 'obstacle_clearance', 'flip_z']


class MotionError(ValueError):
    """No admissible path: unreachable target, a jump between IK solutions (a wrist or elbow
    flip), or a point of the path inside an obstacle. The text says which segment."""


@dataclass
class Waypoint:
    """A tool0 target (4 x 4, world), or with ``joints`` a joint target (then
    ``T_world_tool0`` may be None: it is the FK of the joints). ``linear``: reach it along a
    straight Cartesian line
    from the previous target (interpolated IK), else by a joint-space move. ``contact``: the
    segment starts or ends touching something on purpose (the approach of the cup onto the
    part and the lift off it, the part onto the jig and the retreat, the torch on the seam),
    so its obstacle check allows touching instead of keeping the clearance margin."""

    T_world_tool0: np.ndarray
    linear: bool = False
    contact: bool = False
    label: str = ''
    joints: np.ndarray = None   # (6,) rad: a joint-space target instead of a tool pose


@dataclass
class GraspWaypoints:
    """Tool0 targets of a suction pick: ``pre_grasp`` (the lip ``approach`` m out along the
    normal), ``grasp`` (the lip on the surface, cup axis = -normal) and ``lift`` (the grasp
    raised ``lift`` m along world +z); ``T_world_lip`` is the lip at the grasp."""

    pre_grasp: np.ndarray
    grasp: np.ndarray
    lift: np.ndarray
    T_world_lip: np.ndarray

    def waypoints(self) -> list:
        """The pick as Waypoints: joint move to pre-grasp, straight approach, straight lift."""
        return [Waypoint(self.pre_grasp, label='pre_grasp'),
                Waypoint(self.grasp, linear=True, contact=True, label='grasp'),
                Waypoint(self.lift, linear=True, contact=True, label='lift')]


@dataclass
class JointPath:
    """Timed joint positions: ``times`` (T,) s from the start, increasing, first 0;
    ``positions`` (T, 6) rad; ``labels`` (T,) the waypoint each point belongs to;
    ``tool_poses`` (T, 4, 4) the TCP at each point (FK), world."""

    times: np.ndarray
    positions: np.ndarray
    labels: list
    tool_poses: np.ndarray
    joint_names: list = field(default_factory=list)

    @property
    def duration(self) -> float:
        """Time of the last point, s."""
        return float(self.times[-1])

    def velocities(self) -> np.ndarray:
        """(T - 1, 6) rad/s: the constant joint velocity of each interval."""
        return np.diff(self.positions, axis=0) / np.diff(self.times)[:, None]

    def sample(self, t) -> np.ndarray:
        """(6,) rad: joints at time ``t`` s, linear between points (clamped at both ends)."""
        return np.array([np.interp(t, self.times, self.positions[:, j]) for j in range(6)])


def _checked_pose(T, name) -> np.ndarray:
    T = np.asarray(T, dtype=float)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise ValueError(f'{name} must be a finite 4 x 4 transform, got shape {T.shape}')
    R = T[:3, :3]
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
        raise ValueError(f'{name} has no proper rotation')
    return T


def flip_z(T) -> np.ndarray:
    """The frame turned half a turn about its own x axis (z and y reversed), 4 x 4: a surface
    frame (+z out of the surface) becomes a tool frame looking into it."""
    return np.asarray(T, dtype=float) @ np.diag([1.0, -1.0, -1.0, 1.0])


def spin_towards(T, R_reference) -> np.ndarray:
    """Turn pose ``T`` (4 x 4) about its own z axis by the angle that brings its rotation
    closest (smallest relative angle) to ``R_reference`` (3 x 3): a suction cup or a torch is
    free about its axis, and the arm's current wrist is the best guess of how to hold it."""
    T = np.asarray(T, dtype=float)
    A = np.asarray(R_reference, dtype=float)[:3, :3].T @ T[:3, :3]
    # trace(A Rz(a)) = (A00 + A11) cos a + (A01 - A10) sin a + A22, largest at this a:
    a = np.arctan2(A[0, 1] - A[1, 0], A[0, 0] + A[1, 1])
    c, s = np.cos(a), np.sin(a)
    Rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return make_transform(T[:3, :3] @ Rz, T[:3, 3])


def grasp_waypoints(T_world_grasp, T_tool0_lip, approach=0.06, lift=0.10,
                    R_reference=None) -> GraspWaypoints:
    """Tool0 targets of a suction pick at ``T_world_grasp`` (4 x 4, +z the outward normal,
    m). ``T_tool0_lip`` (4 x 4): the cup's lip in tool0. ``approach`` m: how far out along
    the normal the pre-grasp puts the lip; ``lift`` m: how far the part is raised (world +z)
    after the seal. ``R_reference`` (3 x 3, optional): the tool0 rotation to stay closest to
    (the cup is free about its axis). Raises ValueError on a bad pose or distance."""
    T_grasp = _checked_pose(T_world_grasp, 'T_world_grasp')
    T_tool0_lip = _checked_pose(T_tool0_lip, 'T_tool0_lip')
    if not (np.isfinite(approach) and approach > 0 and np.isfinite(lift) and lift > 0):
        raise ValueError(f'approach and lift must be positive, got {approach}, {lift}')
    T_lip = flip_z(T_grasp)
    T_lip_tool0 = invert_transform(T_tool0_lip)
    if R_reference is not None:
        # Spin the tool0 frame, not the lip, so that the reference is the tool's rotation.
        T_tool = spin_towards(T_lip @ T_lip_tool0, R_reference)
        T_lip = T_tool @ T_tool0_lip
    normal = T_grasp[:3, 2]
    pre = T_lip.copy()
    pre[:3, 3] += approach * normal
    up = T_lip.copy()
    up[2, 3] += lift
    return GraspWaypoints(pre @ T_lip_tool0, T_lip @ T_lip_tool0, up @ T_lip_tool0, T_lip)


def place_pose(T_world_part_goal, T_lip_part, T_tool0_lip) -> np.ndarray:
    """Tool0 pose (4 x 4, world) at which a part held with ``T_lip_part`` (the part frame in
    the cup's lip frame, fixed by the grasp) lies at ``T_world_part_goal`` (its jig pose)."""
    T_goal = _checked_pose(T_world_part_goal, 'T_world_part_goal')
    T_lip_part = _checked_pose(T_lip_part, 'T_lip_part')
    T_tool0_lip = _checked_pose(T_tool0_lip, 'T_tool0_lip')
    return T_goal @ invert_transform(T_lip_part) @ invert_transform(T_tool0_lip)


def place_waypoints(T_world_tool0_place, approach=0.05) -> list:
    """Waypoints of a place: a joint move to ``approach`` m above the place pose (world +z),
    a straight descent onto the jig (contact) and a straight retreat back up. (4 x 4, m)"""
    T = _checked_pose(T_world_tool0_place, 'T_world_tool0_place')
    if not (np.isfinite(approach) and approach > 0):
        raise ValueError(f'approach must be positive, got {approach}')
    above = T.copy()
    above[2, 3] += approach
    return [Waypoint(above, label='pre_place'),
            Waypoint(T, linear=True, contact=True, label='place'),
            Waypoint(above.copy(), linear=True, contact=True, label='retreat')]


def carry_waypoints(T_world_tool0_from, T_world_tool0_to, safe_z) -> list:
    """Joint-move waypoints that carry the tool from above one pose to above another at a
    safe height: tool0 raised to at least ``safe_z`` m (world z) over the start, then moved
    over the goal at that height, keeping the goal's rotation. (4 x 4 poses, m)"""
    A = _checked_pose(T_world_tool0_from, 'T_world_tool0_from')
    B = _checked_pose(T_world_tool0_to, 'T_world_tool0_to')
    if not np.isfinite(safe_z):
        raise ValueError('safe_z must be finite')
    up = A.copy()
    up[2, 3] = max(A[2, 3], safe_z)
    over = B.copy()
    over[2, 3] = max(B[2, 3], safe_z)
    return [Waypoint(up, linear=True, label='carry_up'), Waypoint(over, label='carry_over')]


def _seam_frames(seam, normal, travel_angle, work_angle):
    """Tip rotations (K - 1, 3, 3) for each seam segment: z the torch axis (into the work),
    x the travel direction; tilted ``travel_angle`` about the side axis and ``work_angle``
    about the travel direction."""
    frames = []
    for a, b in zip(seam[:-1], seam[1:]):
        x = b - a
        x = x - (x @ normal) * normal
        length = np.linalg.norm(x)
        if length < 1e-9:
            raise ValueError('seam segments must not be parallel to the normal or empty')
        x /= length
        z = -normal
        y = np.cross(z, x)
        R = np.column_stack([x, y, z])
        ct, st = np.cos(travel_angle), np.sin(travel_angle)
        cw, sw = np.cos(work_angle), np.sin(work_angle)
        R_travel = np.array([[ct, 0.0, st], [0.0, 1.0, 0.0], [-st, 0.0, ct]])
        R_work = np.array([[1.0, 0.0, 0.0], [0.0, cw, -sw], [0.0, sw, cw]])
        frames.append(R @ R_travel @ R_work)
    return frames


def torch_waypoints(seam, normal=(0.0, 0.0, 1.0), approach=0.03, travel_angle=0.0,
                    work_angle=0.0) -> list:
    """Torch-tip waypoints of a weld along ``seam`` ((K >= 2, 3) world polyline, m): a joint
    move to ``approach`` m out along ``normal`` (3,) above the first point, straight lines
    from vertex to vertex with the tip on the seam, turning about the tip at each corner, and
    a straight retreat. The tip frame's z is the torch axis (into the work), its x the travel
    direction; the axis keeps its angles to the seam: ``travel_angle`` (push/drag, rad) and
    ``work_angle`` (sideways, rad) from -normal. The poses are of the torch tip: plan them
    with an ``ArmKinematics`` whose TCP is the tip (``T_tip_tcp`` = tool0 to torch tip), so
    that the straight lines, corners included, are the tip's. Raises ValueError on a bad
    seam, normal or angle."""
    seam = np.asarray(seam, dtype=float)
    if seam.ndim != 2 or seam.shape[1] != 3 or len(seam) < 2 or not np.all(np.isfinite(seam)):
        raise ValueError(f'seam must be a finite (K >= 2, 3) polyline, got {seam.shape}')
    normal = np.asarray(normal, dtype=float)
    if normal.shape != (3,) or not np.linalg.norm(normal) > 0:
        raise ValueError('normal must be a non-zero 3-vector')
    normal = normal / np.linalg.norm(normal)
    if not (abs(travel_angle) < np.pi / 2 and abs(work_angle) < np.pi / 2):
        raise ValueError('travel_angle and work_angle must be within (-pi/2, pi/2)')
    if not (np.isfinite(approach) and approach > 0):
        raise ValueError(f'approach must be positive, got {approach}')
    frames = _seam_frames(seam, normal, travel_angle, work_angle)
    path = [Waypoint(make_transform(frames[0], seam[0] + approach * normal),
                     label='weld_approach'),
            Waypoint(make_transform(frames[0], seam[0]), linear=True, contact=True,
                     label='weld_start')]
    for k, R in enumerate(frames):
        if k > 0:  # a corner: turn the torch about its tip before the next segment
            path.append(Waypoint(make_transform(R, seam[k]), linear=True, contact=True,
                                 label='weld'))
        path.append(Waypoint(make_transform(R, seam[k + 1]), linear=True, contact=True,
                             label='weld'))
    path.append(Waypoint(make_transform(frames[-1], seam[-1] + approach * normal),
                         linear=True, contact=True, label='weld_retreat'))
    return path


def obstacle_clearance(points, boxes) -> np.ndarray:
    """(N,) m: signed distance of each point ((N, 3) world) to the nearest of ``boxes``
    ((B, 2, 3): lower and upper corners, world, m); negative inside a box. inf without boxes."""
    pts = np.asarray(points, dtype=float).reshape(-1, 3)
    boxes = np.asarray(boxes, dtype=float).reshape(-1, 2, 3)
    if len(boxes) == 0:
        return np.full(len(pts), np.inf)
    lo, hi = boxes[None, :, 0], boxes[None, :, 1]
    d = np.maximum(lo - pts[:, None], pts[:, None] - hi)     # (N, B, 3)
    outside = np.linalg.norm(np.maximum(d, 0.0), axis=2)
    inside = np.minimum(d.max(axis=2), 0.0)
    return (outside + inside).min(axis=1)


def _slerp_pose(A, B, s):
    """Pose a fraction s of the way from A to B: linear position, slerp rotation."""
    qa, qb = quat_from_matrix(A[:3, :3]), quat_from_matrix(B[:3, :3])
    if qa @ qb < 0:
        qb = -qb
    angle = np.arccos(np.clip(qa @ qb, -1.0, 1.0))
    if angle < 1e-9:
        q = qa
    else:
        q = (np.sin((1 - s) * angle) * qa + np.sin(s * angle) * qb) / np.sin(angle)
    return make_transform(matrix_from_quat(q), (1 - s) * A[:3, 3] + s * B[:3, 3])


def _quintic(u):
    """Minimum-jerk time scaling s(u), u in [0, 1]: zero velocity and acceleration at ends."""
    return u ** 3 * (10 - 15 * u + 6 * u * u)


def _rotation_between(A, B) -> float:
    R = A[:3, :3].T @ B[:3, :3]
    return float(np.arccos(np.clip((np.trace(R) - 1) / 2, -1.0, 1.0)))


class _Planner:
    """The state of one ``plan_joint_path`` call (the arm, limits, the path so far)."""

    def __init__(self, kin, max_velocity, linear_speed, angular_speed, cartesian_step,
                 max_joint_step, boxes, tool_points, margin, dt):
        self.kin, self.v_max = kin, max_velocity
        self.linear_speed, self.angular_speed = linear_speed, angular_speed
        self.cartesian_step, self.max_joint_step = cartesian_step, max_joint_step
        self.boxes, self.tool_points, self.margin, self.dt = boxes, tool_points, margin, dt

    def solve(self, T, q_seed, label):
        try:
            q = self.kin.ik(T, q_seed).q
        except IKError as exc:
            raise MotionError(f'{label}: target not reachable ({exc})') from exc
        # IK wraps angles to (-pi, pi]; unwrap towards the seed so no joint turns a full turn.
        unwrapped = q_seed + (q - q_seed + np.pi) % (2 * np.pi) - np.pi
        ok = (unwrapped >= self.kin.lower) & (unwrapped <= self.kin.upper)
        return np.where(ok, unwrapped, q)

    def segment(self, q0, T0, wp: Waypoint):
        """Joint positions (n, 6) and times (n,) of one segment, excluding its start."""
        T1 = wp.T_world_tool0
        if wp.linear:
            span = max(np.linalg.norm(T1[:3, 3] - T0[:3, 3]) / self.linear_speed,
                       _rotation_between(T0, T1) / self.angular_speed)
        else:
            q1 = wp.joints if wp.joints is not None else self.solve(T1, q0, wp.label)
            span = float(np.max(np.abs(q1 - q0) / self.v_max))
        # A quintic profile peaks at 1.875 times its mean speed.
        duration = max(1.875 * span, self.dt)
        for _ in range(8):
            n = max(2, int(np.ceil(duration / self.dt)))
            if wp.linear:
                length = np.linalg.norm(T1[:3, 3] - T0[:3, 3])
                n = max(n, int(np.ceil(length / self.cartesian_step)))
            u = np.arange(1, n + 1) / n
            s = _quintic(u)
            if wp.linear:
                qs, q = [], q0
                for sk in s:
                    q_next = self.solve(_slerp_pose(T0, T1, sk), q, wp.label)
                    if np.max(np.abs(q_next - q)) > self.max_joint_step:
                        raise MotionError(
                            f'{wp.label}: joints jump {np.max(np.abs(q_next - q)):.3f} rad '
                            f'between neighbouring points of the straight line (a wrist or '
                            f'elbow flip, or a singularity)')
                    qs.append(q_next)
                    q = q_next
                qs = np.array(qs)
            else:
                qs = q0 + s[:, None] * (q1 - q0)
            times = u * duration
            steps = np.diff(np.vstack([q0, qs]), axis=0) / np.diff(np.r_[0.0, times])[:, None]
            ratio = float(np.max(np.abs(steps) / self.v_max))
            if ratio <= 1.0:
                return qs, times
            duration *= ratio * 1.05
        raise MotionError(f'{wp.label}: no timing within the velocity limits')

    def check_clearance(self, qs, label, contact):
        poses = np.array([self.kin.fk(q) for q in qs])
        if len(self.boxes) == 0:
            return poses
        pts = np.einsum('tij,kj->tki', poses[:, :3, :3], self.tool_points) \
            + poses[:, None, :3, 3]
        clearance = obstacle_clearance(pts.reshape(-1, 3), self.boxes).reshape(len(qs), -1)
        # A contact segment may touch (within float noise of a touch), never enter.
        need = np.full(len(qs), -1e-4 if contact else self.margin)
        worst = clearance.min(axis=1)
        bad = np.flatnonzero(worst < need)
        if bad.size:
            k = int(bad[0])
            raise MotionError(f'{label}: a tool point comes within {worst[k] * 1e3:.1f} mm of '
                              f'an obstacle (needs {need[k] * 1e3:.1f} mm)')
        return poses


def plan_joint_path(kin, q_start, waypoints, max_velocity=None, speed_scale=0.5,
                    linear_speed=0.10, angular_speed=0.8, cartesian_step=0.005,
                    max_joint_step=0.15, obstacles=(), tool_points=None, margin=0.01,
                    dt=0.05) -> JointPath:
    """Timed joint path of arm ``kin`` (an ``ArmKinematics``; its TCP is what the waypoints
    place, tool0 by default) from ``q_start`` ((6,) rad) through ``waypoints`` (Waypoints).

    Each target's IK is seeded by the previous solution (and unwrapped towards it), so the
    arm keeps its configuration. A ``linear`` waypoint is reached along the straight line
    (slerped rotation) sampled every ``cartesian_step`` m or ``dt`` s, each point by IK from
    its neighbour; a jump of more than ``max_joint_step`` rad between neighbours is a flip
    and raises. Other waypoints are joint-space moves. Every segment follows a minimum-jerk
    profile, stretched until no interval exceeds ``max_velocity`` ((6,) rad/s; default the
    URDF's limits times ``speed_scale``); Cartesian segments are timed by ``linear_speed``
    m/s and ``angular_speed`` rad/s. ``tool_points`` ((K, 3) m in the TCP frame, default the
    TCP origin) must stay ``margin`` m out of every ``obstacles`` box ((B, 2, 3) world, lower
    and upper corners) along the whole path, except on ``contact`` segments (the final
    approach and the departure), which may come to touching but not enter. Points are
    ``dt`` s apart at most. Raises MotionError if no admissible path exists, ValueError on
    bad input."""
    q_start = np.asarray(q_start, dtype=float)
    if q_start.shape != (6,) or not np.all(np.isfinite(q_start)):
        raise ValueError(f'q_start must be 6 finite joint positions, got {q_start.shape}')
    if np.any(q_start < kin.lower) or np.any(q_start > kin.upper):
        raise ValueError('q_start is outside the joint limits')
    if not waypoints:
        raise ValueError('no waypoints')
    for wp in waypoints:
        if wp.joints is not None:
            wp.joints = np.asarray(wp.joints, dtype=float)
            if wp.linear or wp.joints.shape != (6,) or np.any(wp.joints < kin.lower) \
                    or np.any(wp.joints > kin.upper):
                raise ValueError(f'waypoint {wp.label!r}: joints must be 6 positions within '
                                 'the limits, reached by a joint move (not linear)')
            wp.T_world_tool0 = kin.fk(wp.joints)
        wp.T_world_tool0 = _checked_pose(wp.T_world_tool0, f'waypoint {wp.label!r}')
    if max_velocity is None:
        ids = [kin.model.getJointId(n) for n in UR5_JOINTS]
        max_velocity = np.array([kin.model.velocityLimit[kin.model.joints[i].idx_v]
                                 for i in ids]) * speed_scale
    max_velocity = np.broadcast_to(np.asarray(max_velocity, dtype=float), (6,))
    if np.any(~(max_velocity > 0)):
        raise ValueError('max_velocity must be positive')
    for name, value in (('linear_speed', linear_speed), ('angular_speed', angular_speed),
                        ('cartesian_step', cartesian_step), ('max_joint_step', max_joint_step),
                        ('dt', dt)):
        if not (np.isfinite(value) and value > 0):
            raise ValueError(f'{name} must be positive, got {value}')
    points = np.zeros((1, 3)) if tool_points is None else np.asarray(tool_points, float)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f'tool_points must be (K, 3), got {points.shape}')
    boxes = np.asarray(obstacles, dtype=float).reshape(-1, 2, 3)
    if np.any(boxes[:, 0] > boxes[:, 1]):
        raise ValueError('an obstacle box has its lower corner above its upper corner')
    planner = _Planner(kin, max_velocity, linear_speed, angular_speed, cartesian_step,
                       max_joint_step, boxes, points, margin, dt)
    q, T = q_start, kin.fk(q_start)
    all_q, all_t, labels = [q_start[None]], [np.zeros(1)], ['start']
    poses = [T[None]]
    t0 = 0.0
    for wp in waypoints:
        qs, times = planner.segment(q, T, wp)
        poses.append(planner.check_clearance(qs, wp.label, wp.contact))
        all_q.append(qs)
        all_t.append(t0 + times)
        labels += [wp.label] * len(qs)
        q, T, t0 = qs[-1], wp.T_world_tool0, t0 + times[-1]
    return JointPath(np.concatenate(all_t), np.vstack(all_q), labels, np.vstack(poses),
                     list(kin.joint_names))
