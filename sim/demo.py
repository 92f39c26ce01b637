"""`workpiece-grasp demo`: the whole cell at work, as a new user first sees it.

Starts ``sim_node`` and the four pipeline nodes as separate processes (local-only discovery, a
domain id of their own), waits until each is up, and runs ``--cycles`` cycles on seeded
scenes: new scene, capture, segmentation, cloud, planes and grasp, then pick, carry, place
and weld. Where the cup reaches no vacuum (``suction/state``), the arm backs off and tries the
next seat of ``grasp/candidates`` that lies ``--regrasp-distance`` from every seat that
failed, up to ``--grasp-attempts`` in all; the sim's cup alone judges a seal, and each
attempted seat's true clearance on the sim's part is reported beside it. Prints a per-stage
table, writes the report folder (pictures like the paper's figures and ``metrics.json``), and
stops every process with SIGINT at the end or on Ctrl-C. A node that dies is restarted and
the cycle it broke is tried again.
"""
import json
import os
from pathlib import Path
import signal
import sys
import time

import cv2
import numpy as np

from workpiece_grasp.conversions import cloud_to_numpy, image_to_numpy, pose_to_matrix
from workpiece_grasp.core.calibration import load_calibration, save_calibration
from workpiece_grasp.core.geometry import invert_transform, transform_points
from workpiece_grasp.orchestration.commander import CellCommander
from workpiece_grasp.orchestration.processes import NodeSpec, NodeStartError, ProcessGroup

__all__ = ['add_arguments', 'run', 'node_specs', 'next_seat']

CONFIG = Path(__file__).resolve().parents[1] / 'config'
STAGES = ('capture', 'segmentation', 'cloud', 'planes_grasp', 'motion')
PLACE_TOLERANCE = (0.002, 2.0)  # m, deg: a placement counts as a success within these
SEAL_WAIT = 0.2      # s the cup is given to evacuate before the lift (counted in the cycle)
RELEASE_WAIT = 0.3   # s for the vacuum to vent and the part to settle on the jig


def add_arguments(parser) -> None:
    """Command-line options of `workpiece-grasp demo`."""
    parser.add_argument('--cycles', type=int, default=3, help='pick cycles (default 3)')
    parser.add_argument('--seed', type=int, default=0, help='seed of the first scene')
    parser.add_argument('--sim-seed', type=int, default=None,
                        help="seed of the sim's textures, lighting and camera noise (default "
                             '--seed; a run of many cycles from seed S has S: --sim-seed S '
                             '--seed S+K shows its cycle K on the same textures and light)')
    parser.add_argument('--report', default='report', help='report folder (default report/)')
    parser.add_argument('--calibration', default=None,
                        help='calibration file (default config/calibration.yaml, else the '
                             "sim's truth)")
    parser.add_argument('--timeout', type=float, default=60.0,
                        help='seconds each stage may take before the cycle fails')
    parser.add_argument('--grasp-method', default='paper',
                        choices=['paper', 'centroid', 'distance_max'],
                        help="the grasp point: the paper's Algorithm 1 or a baseline")
    parser.add_argument('--grasp-attempts', type=int, default=3,
                        help='seats the cup tries per cycle where it reaches no vacuum: the '
                             'grasp, then the next ones of grasp/candidates (default 3; 1: '
                             'no re-grasp)')
    parser.add_argument('--regrasp-distance', type=float, default=0.03,
                        help='least distance (m) of a re-grasp seat from every seat that '
                             'failed (default 0.03: the leak lies somewhere under the 20 mm '
                             'outer radius of the failed seat; in the sim, seats 20-30 mm '
                             'from a failed one leaked 3 of 3, those beyond 30 mm sealed 10 '
                             'of 12)')
    parser.add_argument('--no-pick', dest='pick', action='store_false',
                        help='stop after the grasp (perception only)')
    parser.add_argument('--time-scale', type=float, default=1.0,
                        help='simulated seconds per wall-clock second')
    parser.add_argument('--width', type=int, default=1280, help='camera width')
    parser.add_argument('--height', type=int, default=1024, help='camera height')


def _config_file(name) -> Path:
    """A config file from the source tree or, installed, from the package's share folder."""
    path = CONFIG / name
    if path.exists():
        return path
    from ament_index_python.packages import get_package_share_directory
    return Path(get_package_share_directory('workpiece_grasp')) / 'config' / name


def node_specs(seed, calibration, width, height, match_timeout=60.0, time_scale=1.0,
               grasp_method='paper', sim_seed=None) -> list:
    """The five nodes of the cell with their parameters. ``match_timeout``: how long the
    cloud node holds a capture's inputs while the mask is being computed; ``sim_seed`` the
    seed of the sim's textures, lighting and camera noise (default ``seed``)."""
    cal = f'calibration_file:={calibration}'
    return [
        NodeSpec('sim_node', 'workpiece_grasp_sim.sim_node',
                 ['-p', f'seed:={seed if sim_seed is None else sim_seed}', '-p',
                  f'scene_seed:={seed}', '-p', f'width:={width}', '-p', f'height:={height}',
                  '-p', f'time_scale:={float(time_scale)}']),
        NodeSpec('capture_node', 'workpiece_grasp.nodes.capture_node',
                 ['--params-file', str(_config_file('robot.yaml')), '--params-file',
                  str(_config_file('capture.yaml')), '-p', cal]),
        NodeSpec('segmentation_node', 'workpiece_grasp.nodes.segmentation_node',
                 ['--params-file', str(_config_file('segmentation.yaml'))]),
        NodeSpec('cloud_node', 'workpiece_grasp.nodes.cloud_node',
                 ['--params-file', str(_config_file('cloud.yaml')), '-p', cal,
                  '-p', f'match_timeout:={float(match_timeout)}']),
        NodeSpec('grasp_node', 'workpiece_grasp.nodes.grasp_node',
                 ['--params-file', str(_config_file('grasp.yaml')), '-p',
                  f'method:={grasp_method}']),
    ]


def _calibration(args, report: Path, width, height) -> Path:
    if args.calibration:
        return Path(args.calibration)
    default = CONFIG / 'calibration.yaml'
    if default.exists() and load_calibration(default).width == width:
        return default
    from .dataset import truth_calibration
    from .scene import SimCell
    sim = SimCell(width=width, height=height)
    path = report / 'calibration_truth.yaml'
    save_calibration(truth_calibration(sim), path)
    sim.close()
    print(f'note: no config/calibration.yaml for {width} x {height}; using the sim\'s true '
          f'calibration ({path})')
    return path


def _set_scene_seed(cmd, seed, timeout) -> bool:
    from rclpy.parameter import Parameter
    from rclpy.parameter_client import AsyncParameterClient
    client = AsyncParameterClient(cmd.node, 'sim_node')
    if not client.wait_for_services(timeout_sec=timeout):
        return False
    future = client.set_parameters([Parameter('scene_seed', value=int(seed))])
    return cmd.spin_until(future.done, timeout) and all(
        r.successful for r in future.result().results)


def next_seat(positions, failed, min_distance, after=-1):
    """Index of the first seat after index ``after`` in ``positions`` ((N, 3) m, best first)
    at least ``min_distance`` (m) from every seat in ``failed`` ((F, 3) m, where the cup
    reached no vacuum), or None. The cup says only that it leaked, not where: a seat under
    the footprint that leaked is likely to leak the same way."""
    positions = np.asarray(positions, float).reshape(-1, 3)
    failed = np.asarray(failed, float).reshape(-1, 3)
    for i in range(max(after + 1, 0), len(positions)):
        if not len(failed) or np.linalg.norm(failed - positions[i], axis=1).min() >= \
                min_distance:
            return i
    return None


def _true_clearances(twin, seed, grasps) -> list:
    """For each grasp (4 x 4, world): distance of its point to the true part's nearest edge
    (outline, hole or bend) on the face it lies on, whether it is on material, its height
    off the face and its normal's error."""
    twin.new_scene(seed)
    return [_true_clearance(twin.scene.target, T) for T in grasps]


def _true_clearance(target, grasp_T) -> dict:
    from . import workpieces as wpl
    best = None
    for i, face in enumerate(target.part.faces):
        T_wf = target.T_world_part @ face.T_part_face
        local = transform_points(invert_transform(T_wf), grasp_T[:3, 3][None])[0]
        if best is None or abs(local[2]) < abs(best[1][2]):
            best = (i, local)
    i, local = best
    on = bool(wpl.on_material(target.part, i, local[None, :2])[0])
    dist = float(wpl.edge_distance(target.part, i, local[None, :2])[0])
    normal_true = (target.T_world_part @ target.part.faces[i].T_part_face)[:3, 2]
    angle = float(np.degrees(np.arccos(np.clip(normal_true @ grasp_T[:3, 2], -1, 1))))
    return {'face': i, 'on_material': on, 'clearance': dist if on else -dist,
            'height_off_surface': float(local[2]), 'normal_error_deg': angle}


def _pictures(folder: Path, k: int, got: dict, calibration) -> list:
    """The cycle's pictures; returns their file names."""
    names = []
    amb = image_to_numpy(got['capture/ambient'].msg)
    stripes = image_to_numpy(got['capture/stripes'].msg)
    pair = np.hstack([amb, stripes])[::2, ::2, ::-1]
    cv2.imwrite(str(folder / f'cycle{k}_capture.png'), pair)
    names.append(f'cycle{k}_capture.png')
    if got.get('segmentation/overlay'):
        ov = image_to_numpy(got['segmentation/overlay'].msg)
        cv2.imwrite(str(folder / f'cycle{k}_segmentation.png'), ov[..., ::-1])
        names.append(f'cycle{k}_segmentation.png')
    if got.get('workpiece/points') and got.get('capture/camera_pose'):
        pts, stripe = cloud_to_numpy(got['workpiece/points'].msg)
        T_wc = pose_to_matrix(got['capture/camera_pose'].msg.pose)
        pc = transform_points(invert_transform(T_wc), pts)
        uv, _ = cv2.projectPoints(pc, np.zeros(3), np.zeros(3), calibration.K, calibration.D)
        img = stripes[..., ::-1].copy() // 2
        colours = [(255, 80, 80), (80, 255, 80), (80, 160, 255), (255, 255, 80),
                   (255, 80, 255), (80, 255, 255)]
        s = stripe if stripe is not None else np.zeros(len(pts), int)
        for (u, v), si in zip(uv.reshape(-1, 2), s):
            if 0 <= u < img.shape[1] and 0 <= v < img.shape[0]:
                img[int(v), int(u)] = colours[int(si) % len(colours)]
        cv2.imwrite(str(folder / f'cycle{k}_stripe_points.png'), img)
        names.append(f'cycle{k}_stripe_points.png')
    if got.get('grasp/markers'):
        names.append(_plane_picture(folder / f'cycle{k}_planes_grasp.png',
                                    got['grasp/markers'].msg, got.get('grasp/pose')))
    return names


def _plane_picture(path: Path, markers, pose, size=640) -> str:
    """The cloud seen along the grasp normal, planes coloured (grasp/markers), candidates in
    blue, re-grasp seats in orange, the chosen point in green with the cup's rim."""
    layers = {m.ns: m for m in markers.markers if m.ns}
    pts = [np.array([[p.x, p.y, p.z] for p in m.points]) for m in markers.markers
           if m.ns == 'planes' and m.points]
    if not pts:
        return path.name
    allp = np.vstack(pts)
    if pose is not None:
        T = pose_to_matrix(pose.msg.pose)
    else:
        T = np.eye(4)
        T[:3, 3] = allp.mean(axis=0)
    local = [transform_points(invert_transform(T), p)[:, :2] for p in pts]
    lo = np.min(np.vstack(local), axis=0) - 0.01
    span = float(np.max(np.max(np.vstack(local), axis=0) + 0.01 - lo))
    scale = (size - 1) / span
    img = np.full((size, size, 3), 255, np.uint8)

    def px(xy):
        return (int((xy[0] - lo[0]) * scale), int(size - 1 - (xy[1] - lo[1]) * scale))
    for m, loc in zip([m for m in markers.markers if m.ns == 'planes' and m.points], local):
        colour = tuple(int(255 * c) for c in (m.color.b, m.color.g, m.color.r))
        for xy in loc:
            cv2.circle(img, px(xy), 1, colour, -1)
    for ns, colour in (('candidates', (255, 80, 20)), ('retry_seats', (20, 130, 240))):
        if ns in layers:
            cand = np.array([[p.x, p.y, p.z] for p in layers[ns].points])
            for xy in transform_points(invert_transform(T), cand)[:, :2]:
                cv2.circle(img, px(xy), 5, colour, 2)
    if pose is not None:
        cv2.circle(img, px((0, 0)), 6, (0, 170, 0), -1)
        if 'cup' in layers:
            r = layers['cup'].scale.x / 2
            cv2.circle(img, px((0, 0)), max(1, int(r * scale)), (0, 170, 0), 2)
    cv2.imwrite(str(path), img)
    return path.name


def _cycle(cmd, group, twin, geom, seed, args, folder, k, calibration) -> dict:
    record = {'seed': seed, 'success': False, 'stage_seconds': {}, 'reason': ''}
    t = args.timeout
    if not _set_scene_seed(cmd, seed, t):
        record['reason'] = 'could not set sim_node scene_seed'
        return record
    ok, message = cmd.reset(t)
    if not ok:
        record['reason'] = f'sim/reset: {message}'
        return record
    record['scene'] = message
    called = time.monotonic()
    stamp, seconds, reason = cmd.capture(t)
    record['stage_seconds']['capture'] = round(seconds, 3)
    if stamp is None:   # a camera frame that never came, say: the cycle is tried again
        record['reason'] = f'capture: {reason}'
        record['lost'] = 'capture'
        return record
    got = {'capture/ambient': cmd.wait_for('capture/ambient', stamp, t),
           'capture/stripes': cmd.wait_for('capture/stripes', stamp, t),
           'capture/camera_pose': cmd.wait_for('capture/camera_pose', stamp, t)}
    chain = [('segmentation', 'segmentation/mask'), ('cloud', 'workpiece/points'),
             ('planes_grasp', 'grasp/pose')]
    previous = got['capture/ambient'].arrived if got['capture/ambient'] else time.monotonic()
    for stage, topic in chain:
        if topic == 'grasp/pose':
            got[topic], no_grasp = cmd.wait_for_grasp(stamp, t)
            if no_grasp:   # grasp_node answered: no admissible grasp (not a lost message)
                why = _last_warning(group, 'grasp_node')
                record['reason'] = f'{stage}: no admissible grasp {why}'
                break
        else:
            got[topic] = cmd.wait_for(topic, stamp, t)
        if got[topic] is None:
            record['reason'] = f'{stage}: no {topic} for the capture within {t:.0f} s'
            record['lost'] = topic
            break
        record['stage_seconds'][stage] = round(got[topic].arrived - previous, 3)
        previous = got[topic].arrived
    for topic in ('segmentation/overlay', 'grasp/markers', 'grasp/candidates'):
        got[topic] = cmd.wait_for(topic, stamp, 2.0 if got.get('grasp/pose') else 0.2)
    record['pictures'] = _pictures(folder, k, got, calibration)
    if got.get('grasp/pose') is None:
        return record
    # The capture call to grasp/pose: the stages overlap (segmentation starts on the ambient
    # frame while the stripe frame is taken), so their sum would count the overlap twice.
    record['perception_seconds'] = round(got['grasp/pose'].arrived - called, 3)
    T = pose_to_matrix(got['grasp/pose'].msg.pose)
    record['grasp'] = {'position': T[:3, 3].round(6).tolist(),
                       'normal': T[:3, 2].round(6).tolist()}
    # The seats the cup may try, best first: the grasp, then the rest of grasp/candidates.
    cands = got.get('grasp/candidates')
    seats = [T] + [M for M in (pose_to_matrix(q) for q in (cands.msg.poses if cands else []))
                   if np.linalg.norm(M[:3, 3] - T[:3, 3]) > 1e-6]
    truths = _true_clearances(twin, seed, seats)
    record['truth'] = truths[0]
    record['seats'] = [{'position': M[:3, 3].round(6).tolist(),
                        'normal': M[:3, 2].round(6).tolist(),
                        'true_clearance': round(truth['clearance'], 5),
                        'on_material': truth['on_material']} for M, truth in zip(seats, truths)]
    if not args.pick:   # perception only: would the grasp seal on the true part?
        inner = geom.cfg['carry_arm']['cup_inner_radius']
        record['success'] = bool(truths[0]['on_material'] and truths[0]['clearance'] > inner)
        if not record['success']:
            first = truths[0]
            record['reason'] = ('grasp: true clearance '
                                + _truth_text(first['clearance'], first['on_material']))
        return record
    footprint = None
    if got.get('segmentation/mask') and got.get('capture/camera_pose'):
        from workpiece_grasp.orchestration.pick import silhouette_on_plane
        footprint = silhouette_on_plane(image_to_numpy(got['segmentation/mask'].msg),
                                        calibration.K, calibration.D,
                                        pose_to_matrix(got['capture/camera_pose'].msg.pose), T)
    _pick(cmd, geom, seats, truths, got['grasp/markers'], record, args, footprint)
    return record


def _truth_text(clearance, on_material) -> str:
    return f'{clearance * 1e3:.1f} mm' + ('' if on_material else ' (off the part)')


def _last_warning(group, name) -> str:
    """The node's last warning line, in brackets ('' when it logged none)."""
    lines = [line for line in group.tail(name, 40).splitlines() if '[WARN]' in line]
    return f'[{name}: {lines[-1].split("]: ", 1)[-1]}]' if lines else ''


def _planes(markers) -> list:
    """The points (N, 3) of each plane in grasp/markers, in the node's order (marker id: the
    largest plane, the grasped one, first; the markers' points are thinned)."""
    planes = [m for m in markers.msg.markers if m.ns == 'planes' and m.points] if markers else []
    planes.sort(key=lambda m: m.id)
    return [np.array([[p.x, p.y, p.z] for p in m.points]) for m in planes]


def _payload(markers):
    """The grasp node's estimate of the part, ``(mass kg, centre of mass (3,) world)``, from
    its ``payload`` marker (its text the mass, its position the centre of mass), or None."""
    for m in markers.msg.markers if markers else []:
        if m.ns == 'payload' and m.text.endswith(' kg'):
            p = m.pose.position
            return float(m.text.split()[0]), np.array([p.x, p.y, p.z])
    return None


def _pick(cmd, geom, seats, truths, markers, record, args, footprint=None) -> None:
    """Pick, carry, place and weld; fills ``record`` (attempts, success, placement error,
    reasons). ``seats``: grasp poses (4 x 4, world), best first, the grasp first, with their
    true clearances ``truths``; where the cup reaches no vacuum the arm backs off and tries
    the next seat ``args.regrasp_distance`` from every failed one, ``args.grasp_attempts`` in
    all. ``footprint``: the part's silhouette on the grasped plane (world), kept off the
    stops."""
    from workpiece_grasp.core.motion import MotionError
    from workpiece_grasp.orchestration.pick import plan_pick, plan_weld, plan_weld_park, \
        pose_error
    t0 = time.monotonic()
    timeout = args.timeout
    carry, weld = geom.carry, geom.weld
    planes = _planes(markers)
    q_view = cmd.joint_positions(carry.joint_names)
    if not planes or q_view is None:
        record['reason'] = 'motion: no plane points or no joint state'
        return
    payload = _payload(markers)
    if payload is not None:
        record['payload'] = {'mass': round(payload[0], 4), 'com': payload[1].round(5).tolist()}
    before = cmd.get_truth(timeout)
    T_pick = np.asarray(before['target']['T_world_part']).reshape(4, 4)

    def move(arm, path, what):
        ok, _, reason = cmd.move(arm, path.joint_names, path.times, path.positions,
                                 timeout=timeout + path.duration)
        if not ok:
            record['reason'] = f'motion ({what}): {reason}'
        return ok
    q_weld = cmd.joint_positions(weld.joint_names)
    park = np.asarray(geom.cfg['motion']['weld_park'], float)
    if q_weld is not None and np.max(np.abs(q_weld - park)) > 1e-3:
        # Out of the carry arm's way before the first carry (later welds end there).
        if not move('welding_arm', plan_weld_park(geom, q_weld), 'welding arm to its park'):
            return
    positions = np.array([T[:3, 3] for T in seats])
    attempts = record['grasp_attempts'] = []
    failed = []
    regrasp = 0.0   # simulated s of the seats that did not seal: approach, wait, back off
    plan = None
    i = 0
    while i is not None and sum(a['sealed'] is not None for a in attempts) < \
            args.grasp_attempts:
        attempt = {'seat': i, 'position': positions[i].round(6).tolist(),
                   'true_clearance': round(truths[i]['clearance'], 5),
                   'on_material': truths[i]['on_material']}
        attempts.append(attempt)
        try:
            # From where the arm is: the view pose, or where it backed off to.
            candidate = plan_pick(geom, cmd.joint_positions(carry.joint_names), seats[i],
                                  planes[0], footprint, payload, np.vstack(planes),
                                  q_next=q_view)
        except (MotionError, ValueError) as exc:
            # Not tried (the arm did not move): says nothing of the seats around it.
            attempt.update(sealed=None, reason=f'motion: {exc}')
            record['reason'] = attempt['reason']
            i = next_seat(positions, failed, args.regrasp_distance, i)
            continue
        if not move('carry_arm', candidate.approach, 'approach'):
            attempt.update(sealed=None, reason=record['reason'])
            return
        cmd.suction(True, timeout)
        sealed = cmd.wait_suction(True, 3.0)
        attempt['sealed'] = sealed
        if sealed:
            plan = candidate
            attempt['reason'] = 'vacuum reached'
            break
        info = cmd.get_truth(timeout) or {}
        attempt['reason'] = info.get('suction', {}).get('reason', '?')
        record['reason'] = f'no seal: {attempt["reason"]}'
        cmd.suction(False, timeout)
        # The arm is at the grasp: back along its approach to where it came from.
        backed = move('carry_arm', candidate.approach.reversed(), 'back off')
        regrasp += 2 * candidate.approach.duration + SEAL_WAIT
        failed.append(positions[i])
        if not backed:
            return
        i = next_seat(positions, failed, args.regrasp_distance, i)
    record['sealed'] = plan is not None
    record['regrasp_sim_seconds'] = round(regrasp, 3)
    if plan is None:
        tried = sum(a['sealed'] is not None for a in attempts)
        if tried > 1:
            record['reason'] += f' ({tried} seats tried)'
        return
    record['reason'] = ''
    record['grasp'] = {'position': attempt['position'],
                       'normal': seats[i][:3, 2].round(6).tolist(), 'seat': i}
    # The sim puts the arm at its view pose with the scene; in a steady run the arm comes
    # there from the jig, where the last cycle let go of its part: the retreat goes on to
    # this view pose (the next one's stand-in), and that move counts.
    up = max(k for k, label in enumerate(plan.retreat.labels) if label == 'retreat')
    to_view = plan.retreat.duration - float(plan.retreat.times[up])
    sim_seconds = to_view + regrasp + plan.approach.duration
    # Where the simulated cycle goes (s): each move by waypoint, the waits.
    record['cycle_parts'] = {'to_view': round(to_view, 3), 'regrasp': round(regrasp, 3),
                             'approach': _rounded(plan.approach.durations()),
                             'seal_wait': SEAL_WAIT,
                             'transfer': _rounded(plan.transfer.durations()),
                             'release_wait': RELEASE_WAIT,
                             'retreat': round(float(plan.retreat.times[up]), 3)}
    sim_seconds += SEAL_WAIT
    if not move('carry_arm', plan.transfer, 'carry and place'):
        return
    sim_seconds += plan.transfer.duration
    held = cmd.suction_state is True
    cmd.suction(False, timeout)
    cmd.wait_suction(False, 3.0)
    cmd.spin_until(lambda: False, RELEASE_WAIT)  # the part settles on the jig
    after = cmd.get_truth(timeout)
    # The cup keeps the time of its last loss: a loss in this cycle is a newer one.
    lost_before = before['suction'].get('lost_at')
    record['seal_held'] = bool(held and after['suction'].get('lost_at') == lost_before)
    T_final = np.asarray(after['target']['T_world_part']).reshape(4, 4)
    err_m, err_deg = pose_error(T_final, plan.T_shift @ T_pick)
    record['placement_error'] = {'m': round(err_m, 6), 'deg': round(err_deg, 4)}
    ok_retreat = move('carry_arm', plan.retreat, 'retreat')
    sim_seconds += RELEASE_WAIT + plan.retreat.times[up]
    try:
        weld_path = plan_weld(geom, cmd.joint_positions(weld.joint_names), plan.seam)
        back = plan_weld_park(geom, weld_path.positions[-1])
        welded = move('welding_arm', weld_path, 'weld') and \
            move('welding_arm', back, 'welding arm to its park')
        # The welding arm works while the carry arm fetches the next part: not in the cycle.
        record['weld_sim_seconds'] = round(weld_path.duration + back.duration, 3)
    except (MotionError, ValueError) as exc:
        welded = False
        record['reason'] = f'weld: {exc}'
    record['welded'] = welded
    record['cycle_sim_seconds'] = round(sim_seconds, 3)
    record['stage_seconds']['motion'] = round(time.monotonic() - t0, 3)
    placed = err_m <= PLACE_TOLERANCE[0] and err_deg <= PLACE_TOLERANCE[1]
    # The criterion: lifted, carried and placed within tolerance (a seal that lets go
    # as the part meets the jig still placed it; one lost on the way drops it, and fails).
    record['success'] = bool(placed and ok_retreat and welded)
    if not placed and not record['reason']:
        record['reason'] = (f'placed {err_m * 1e3:.1f} mm, {err_deg:.2f} deg off the jig pose'
                            + ('' if record['seal_held'] else ' (seal lost: '
                               f'{after["suction"].get("lost_reason", "")})'))


def _rounded(durations) -> dict:
    return {label: round(seconds, 3) for label, seconds in durations.items()}


def _print_row(record):
    st = record['stage_seconds']
    cells = ' '.join(f'{st[s] * 1e3:8.0f}' if s in st else f'{"-":>8}' for s in STAGES)
    clear = record.get('truth', {}).get('clearance')
    clear = f'{clear * 1e3:6.1f}' if clear is not None else f'{"-":>6}'
    seal = {True: 'held', False: 'lost'}.get(record.get('seal_held'), '-')
    err = record.get('placement_error')
    place = f'{err["m"] * 1e3:5.2f} {err["deg"]:5.2f}' if err else f'{"-":>5} {"-":>5}'
    tries = record.get('grasp_attempts', [])
    print(f'{record["seed"]:6d} {cells} {clear} {seal:>5} {place} '
          f'{"yes" if record["success"] else "no ":>4} {len(tries):5d}  {record["reason"]}',
          flush=True)
    if len(tries) > 1:   # a re-grasp: every seat the cup tried
        for a in tries:
            verdict = {True: 'sealed', False: 'no seal', None: 'not tried'}[a['sealed']]
            where = np.round(np.array(a['position']) * 1e3, 1)
            truth = _truth_text(a['true_clearance'], a['on_material'])
            print(f'{"":8s}seat {a["seat"]} at {where} mm, true clearance {truth}: {verdict} '
                  f'({a["reason"]})', flush=True)


def _raise_interrupt(signum, frame):
    """SIGTERM's handler: the demo's Ctrl-C path (KeyboardInterrupt, the signal number as its
    argument)."""
    raise KeyboardInterrupt(signum)


def run(args) -> int:
    """Run the demo; exit 0 when every process stopped cleanly."""
    from .scene import SimCell
    if args.grasp_attempts < 1:
        print('demo: --grasp-attempts must be at least 1', file=sys.stderr)
        return 2
    report = Path(args.report)
    report.mkdir(parents=True, exist_ok=True)
    domain = int(os.environ.get('ROS_DOMAIN_ID', str(10 + os.getpid() % 80)))
    calibration_path = _calibration(args, report, args.width, args.height)
    calibration = load_calibration(calibration_path)
    group = ProcessGroup(node_specs(args.seed, calibration_path, args.width, args.height,
                                    args.timeout, args.time_scale, args.grasp_method,
                                    args.sim_seed),
                         domain, report / 'logs')
    cmd = CellCommander(domain)
    twin = SimCell(seed=args.seed, width=320, height=256)
    from workpiece_grasp.orchestration.pick import CellGeometry
    geom = CellGeometry.load(_config_file('cell.yaml'))
    records = []
    codes = {}
    interrupted = None
    # SIGTERM (`kill PID`, a service manager) stops the demo as Ctrl-C does: the nodes are
    # stopped, the report written.
    previous = signal.signal(signal.SIGTERM, _raise_interrupt)
    try:
        print(f'starting sim_node and 4 nodes (ROS_DOMAIN_ID={domain}, logs in '
              f'{report / "logs"}) ...', flush=True)
        group.start_all()
        up = group.wait_until_up(cmd.node, timeout=180, spin=cmd.spin)
        print(f'all nodes up in {up:.1f} s; {args.cycles} cycles from seed {args.seed}')
        print(f'{"seed":>6} ' + ' '.join(f'{s[:8]:>8}' for s in STAGES)
              + '  clear  seal  mm   deg   ok seats  (stage times ms; clearance, '
              'placement mm)')
        for k in range(args.cycles):
            seed = args.seed + k
            for attempt in range(3):
                record = _cycle(cmd, group, twin, geom, seed, args, report, k, calibration)
                record['attempts'] = attempt + 1
                restarted = group.restart_dead(cmd.node)
                if restarted:
                    record['restarted'] = restarted
                    print(f'  {restarted} died during the cycle: restarted, trying again',
                          flush=True)
                    group.wait_until_up(cmd.node, timeout=180, spin=cmd.spin)
                elif record.get('lost') and attempt < 2:
                    # Every node alive, yet a stage's output never came (a message lost to
                    # a late endpoint match, say): the cycle is run again, once or twice.
                    print(f'  {record["reason"]}: trying the cycle again', flush=True)
                else:
                    break
            records.append(record)
            _print_row(record)
    except KeyboardInterrupt as exc:
        interrupted = exc.args[0] if exc.args else signal.SIGINT
        print(f'interrupted ({signal.Signals(interrupted).name}): stopping the nodes',
              file=sys.stderr)
    except NodeStartError as exc:
        print(f'demo: {exc}', file=sys.stderr)
    except Exception:  # report what was done so far, then the error
        import traceback
        traceback.print_exc()
        records.append({'seed': None, 'success': False, 'stage_seconds': {},
                        'reason': 'orchestrator error (traceback above)'})
    finally:
        # A second Ctrl-C or SIGTERM must not cut the nodes' stop short and leave them
        # running: stop_all has its own deadline (SIGKILL after it).
        held = {sig: signal.signal(sig, signal.SIG_IGN)
                for sig in (signal.SIGINT, signal.SIGTERM)}
        codes = group.stop_all()
        cmd.close()
        twin.close()
        signal.signal(signal.SIGINT, held[signal.SIGINT])
        signal.signal(signal.SIGTERM, previous)
    ok = sum(r['success'] for r in records)
    metrics = {'cycles': records, 'successes': ok, 'exit_codes': codes,
               'calibration': str(calibration_path)}
    (report / 'metrics.json').write_text(json.dumps(metrics, indent=1))
    what = 'picked, placed and welded' if args.pick else 'found an admissible grasp'
    print(f'{ok}/{len(records)} cycles {what}; report in {report}/ '
          f'(metrics.json, {sum(len(r.get("pictures", [])) for r in records)} pictures); '
          f'node exit codes {codes}')
    clean = bool(codes) and all(c == 0 for c in codes.values())
    if interrupted:
        return 128 + interrupted if clean else 1
    return 0 if clean and len(records) == args.cycles else 1
