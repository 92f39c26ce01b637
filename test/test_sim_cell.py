"""The simulated cell against its own ground truth: projection, depth, stripes, masks, FK."""
import cv2
import numpy as np
import pybullet as p
import pytest
import yaml

from workpiece_grasp.core.geometry import invert_transform, make_transform, transform_points
from workpiece_grasp_sim import workpieces as wpl
from workpiece_grasp_sim.camera import CameraModel, DistortionMap, render_pass
from workpiece_grasp_sim.rendering import surface_frame
from workpiece_grasp_sim.scene import SimCell


@pytest.fixture(scope='module')
def sim():
    s = SimCell(seed=3)
    s.new_scene(5, distractors=2, kind='plate')
    yield s
    s.close()


@pytest.fixture(scope='module')
def frames(sim):
    rng = np.random.default_rng(0)
    return sim.capture(rng, projector_on=False), sim.capture(rng, projector_on=True)


def _undistorted_rays(sim, uv):
    m = sim.camera_model
    xy = cv2.undistortPoints(uv.reshape(-1, 1, 2).astype(np.float64), m.K, m.D, None, None,
                             None, (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-10))
    return np.column_stack([xy.reshape(-1, 2), np.ones(len(uv))])


def test_world_point_projects_to_predicted_pixel(sim):
    """A small marker square on the table: its silhouette centroid is where the intrinsics
    and distortion put its centre (to 0.5 px)."""
    c = sim.cell.client
    T_wc = sim.cell.camera_pose()
    m = sim.camera_model
    results = []
    for du, dv in [(0.0, 0.0), (0.09, 0.06), (-0.1, -0.07), (0.12, -0.08)]:
        # A 3 mm square in front of the camera, facing it, at 0.35 m.
        centre_cam = np.array([du, dv, 0.35])
        centre = transform_points(T_wc, centre_cam[None])[0]
        vis = p.createVisualShape(p.GEOM_BOX, halfExtents=[0.0015, 0.0015, 0.0002],
                                  rgbaColor=[1, 0, 0, 1], physicsClientId=c)
        body = p.createMultiBody(0, -1, vis, basePosition=centre.tolist(),
                                 baseOrientation=wpl.quat_from_matrix(T_wc[:3, :3]).tolist(),
                                 physicsClientId=c)
        _, depth, seg = render_pass(c, T_wc, m, colour=False)
        p.removeBody(body, physicsClientId=c)
        # The ideal render (no distortion) and the sensor's label image (distorted).
        for labels, D in ((seg, np.zeros(5)), (DistortionMap(m).labels(seg), m.D)):
            ys, xs = np.nonzero(labels == body)
            assert xs.size > 20
            predicted, _ = cv2.projectPoints(centre_cam[None], np.zeros(3), np.zeros(3), m.K, D)
            results.append(np.hypot(xs.mean() - predicted[0, 0, 0],
                                    ys.mean() - predicted[0, 0, 1]))
    assert max(results) < 0.5, results
    assert min(results) < 0.05  # the ideal render is exact


def test_depth_back_projects_onto_table(sim, frames):
    ambient, _ = frames
    table = sim.cell.static_bodies['table']
    mask = cv2.erode((ambient.instance == table).astype(np.uint8), np.ones((5, 5), np.uint8))
    vs, us = np.nonzero(mask)
    pick = np.random.default_rng(1).choice(us.size, 5000, replace=False)
    uv = np.column_stack([us[pick], vs[pick]]).astype(float)
    rays = _undistorted_rays(sim, uv)
    pts_cam = rays * ambient.depth[vs[pick], us[pick]][:, None]
    pts = transform_points(ambient.T_world_camera, pts_cam)
    assert np.abs(pts[:, 2]).max() < 0.5e-3, np.abs(pts[:, 2]).max()


def test_stripe_centres_lie_on_their_light_plane(sim):
    """Where a light sheet's profile peaks, the surface point lies on that light plane."""
    m = sim.camera_model
    T = sim.cell.camera_pose()
    albedo, depth, seg = render_pass(sim.cell.client, T, m.scaled(m.width, m.height))
    frame = surface_frame(depth, seg, m.scaled(m.width, m.height), T)
    _, intensity, index = sim.projector.radiance(sim.cell.client, frame, T,
                                                 np.ones(seg.shape, np.float32))
    planes = sim.projector.planes_in_camera()
    assert len(np.unique(index[index >= 0])) == sim.projector.planes
    # Profile near its maximum: within 0.2 sigma of the plane's centre line.
    profile_peak = intensity > 0
    pc = frame.points_cam
    checked = 0
    for i, (a, b, c, d) in enumerate(planes):
        sel = (index == i) & profile_peak & frame.valid
        dist = np.abs(pc[sel] @ np.array([a, b, c]) - d)
        rng_dist = np.linalg.norm(pc[sel], axis=1)
        near = dist < 0.2 * sim.projector.sigma * rng_dist
        # Every pixel that close to plane i is assigned to plane i and lit strongly.
        assert near.sum() > 50
        assert np.all(intensity[sel][near] > 0.0)
        # and the brightest pixels along it are on the plane to within 0.6 sigma of angle.
        top = intensity[sel] > np.percentile(intensity[sel], 99)
        assert np.all(dist[top] < 0.6 * sim.projector.sigma * rng_dist[top] + 1e-4)
        checked += top.sum()
    assert checked > 100


def test_stripe_image_is_ambient_plus_red_stripes(frames):
    ambient, stripes = frames
    a = ambient.image.astype(float)
    s = stripes.image.astype(float)
    on = stripes.stripe_index >= 0
    red_gain = (s[..., 0] - a[..., 0])[on].mean()
    green_gain = (s[..., 1] - a[..., 1])[on].mean()
    assert red_gain > 5 * max(green_gain, 0.5)
    # Away from stripes the two images differ only by noise.
    off = ~cv2.dilate(on.astype(np.uint8), np.ones((9, 9), np.uint8)).astype(bool)
    assert abs((s - a)[off].mean()) < 1.0


def test_mask_is_visible_silhouette_of_target(sim, frames):
    ambient, _ = frames
    target = sim.scene.target
    mask = ambient.instance == target.body
    assert mask.sum() > 5000
    # Every mask pixel back-projects onto the target's top surface (within its thickness).
    vs, us = np.nonzero(cv2.erode(mask.astype(np.uint8), np.ones((3, 3), np.uint8)))
    rays = _undistorted_rays(sim, np.column_stack([us, vs]).astype(float))
    pts = transform_points(ambient.T_world_camera, rays * ambient.depth[vs, us][:, None])
    plane = wpl.top_planes(target.part, target.T_world_part)[0]
    dist = np.abs(pts @ plane['normal'] - plane['offset'])
    assert np.percentile(dist, 99) < 1e-5  # the top face, to rendering precision
    assert dist.max() < target.part.thickness + 0.5e-3  # the rest: sheet edges, hole walls
    # Hole centres (seen through) are not in the mask.
    face = target.part.faces[0]
    for hole in face.holes:
        centre_face = np.r_[hole.mean(axis=0), 0.0]
        T_wf = target.T_world_part @ face.T_part_face
        cw = transform_points(T_wf, centre_face[None])
        cc = transform_points(invert_transform(ambient.T_world_camera), cw)
        uv, _ = cv2.projectPoints(cc, np.zeros(3), np.zeros(3), sim.camera_model.K,
                                  sim.camera_model.D)
        u, v = np.round(uv.ravel()).astype(int)
        if 0 <= u < mask.shape[1] and 0 <= v < mask.shape[0] and \
                wpl.edge_distance(target.part, 0, hole.mean(axis=0)[None])[0] > 0.003:
            assert not mask[v, u]


def test_pinocchio_fk_agrees_with_pybullet(sim):
    rng = np.random.default_rng(4)
    worst = 0.0
    for arm in ('carry_arm', 'welding_arm'):
        kin = sim.cell.kinematics[arm]
        q0 = sim.cell.joints(arm)
        for _ in range(20):
            q = rng.uniform(-np.pi, np.pi, 6)
            sim.cell.set_joints(arm, q)
            T_pb = sim.cell.link_pose(arm, 'tool0')
            T_pin = kin.fk(q)
            worst = max(worst, np.linalg.norm(T_pb[:3, 3] - T_pin[:3, 3]))
            assert np.allclose(T_pb[:3, :3], T_pin[:3, :3], atol=1e-6)
        if arm == 'carry_arm':
            for link in ('camera_optical_frame', 'projector_frame', 'cup_lip'):
                T_pb = sim.cell.link_pose(arm, link)
                T_pin = kin.fk(sim.cell.joints(arm)) @ sim.cell.tool_frames[link]
                assert np.allclose(T_pb, T_pin, atol=1e-6)
        sim.cell.set_joints(arm, q0)
    assert worst < 1e-4


def test_ik_reaches_view_pose(sim):
    kin = sim.cell.kinematics['carry_arm']
    q0 = np.asarray(sim.cell.cfg['carry_arm']['home'])
    target = make_transform(np.diag([1.0, -1.0, -1.0]), [0.5, 0.2, 0.45])
    sol = kin.ik(target, q0)
    assert np.allclose(kin.fk(sol.q), target, atol=1e-5)
    with pytest.raises(ValueError):
        kin.ik(make_transform(None, [3.0, 0.0, 0.5]), q0)


def test_product_config_matches_sim_cell(sim):
    from pathlib import Path
    cfg = yaml.safe_load((Path(__file__).parents[1] / 'config' / 'robot.yaml').read_text())
    params = cfg['capture_node']['ros__parameters']
    assert params['arm_base_xyz'] == sim.cell.cfg['carry_arm']['base']['position']
    assert params['arm_base_yaw'] == sim.cell.cfg['carry_arm']['base']['yaw']


def test_scene_is_deterministic():
    a, b = SimCell(seed=1, width=320, height=256), SimCell(seed=1, width=320, height=256)
    try:
        for s in (a, b):
            s.new_scene(11)
        assert np.allclose(a.scene.target.T_world_part, b.scene.target.T_world_part)
        assert np.allclose(a.cell.joints('carry_arm'), b.cell.joints('carry_arm'))
        ia = a.capture(np.random.default_rng(2)).image
        ib = b.capture(np.random.default_rng(2)).image
        assert np.array_equal(ia, ib)
    finally:
        a.close()
        b.close()


def test_camera_model_scaling_keeps_pixel_centres():
    m = CameraModel(1280, 1024, 1400.0, 1400.0, 639.5, 511.5)
    h = m.scaled(640, 512)
    assert h.cx == pytest.approx(319.5) and h.fx == pytest.approx(700.0)


def test_render_cache_survives_resting_jitter_not_motion():
    # Seed 1009's target rocks by micrometres on the table for seconds after the settle: the
    # capture must reuse the render of the view (the rounded key forced a full render), yet
    # a part moved by a tenth of a millimetre must be rendered anew.
    s = SimCell(seed=1, width=160, height=128)
    try:
        s.new_scene(1009)
        ideal = s.prerender()
        s.cell.step(240)   # one second of physics with the arm standing still
        s.capture(np.random.default_rng(0))
        assert s._ideal is ideal
        body = s.scene.target.body
        pos, orn = p.getBasePositionAndOrientation(body, physicsClientId=s.cell.client)
        p.resetBasePositionAndOrientation(body, [pos[0] + 1e-4, pos[1], pos[2]], orn,
                                          physicsClientId=s.cell.client)
        s.capture(np.random.default_rng(0))
        assert s._ideal is not ideal
    finally:
        s.close()


def test_same_view_tolerates_micrometres_and_sign_of_quaternion():
    from workpiece_grasp_sim.scene import _same_view
    T = np.eye(4)
    poses = np.array([[0.5, 0.2, 0.01, 0.0, 0.0, 0.0, 1.0]])
    radius = np.array([0.1])
    key = (3, T, poses, radius)
    jitter = poses + [[2e-6, -2e-6, 1e-6, 0.0, 0.0, 0.0, 0.0]]
    assert _same_view(key, (3, T.copy(), jitter, radius))
    assert _same_view(key, (3, T.copy(), poses * [[1, 1, 1, -1, -1, -1, -1]], radius))
    assert not _same_view(key, (4, T, poses, radius))              # scene changed
    tilted = poses.copy()
    tilted[0, 3:] = [np.sin(5e-4), 0.0, 0.0, np.cos(5e-4)]          # 1 mrad: 0.1 mm at 0.1 m
    assert not _same_view(key, (3, T, tilted, radius))
    moved_camera = T.copy()
    moved_camera[0, 3] = 1e-5
    assert not _same_view(key, (3, moved_camera, poses, radius))


def test_capture_from_the_cached_optics_equals_the_full_sensor_model():
    from workpiece_grasp_sim.rendering import sensor
    s = SimCell(seed=2, width=160, height=128)
    try:
        s.new_scene(4)
        ideal = s.prerender()
        assert set(ideal.exposed) == {False, True}
        for on in (False, True):
            radiance = ideal.radiance + ideal.stripes if on else ideal.radiance
            full = sensor(radiance, s.camera_model, s.distortion, s.lighting,
                          np.random.default_rng(9), gain=ideal.gain)
            frame = s.capture(np.random.default_rng(9), projector_on=on).image
            assert np.array_equal(frame, full)
        assert not np.array_equal(s.capture(np.random.default_rng(1)).image,
                                  s.capture(np.random.default_rng(2)).image)  # noise per frame
    finally:
        s.close()
