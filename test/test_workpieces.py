"""Tests of the sim's workpiece library: analytic mass properties, planes, polygon queries,
determinism, closed meshes, resting stability in PyBullet and a top-down render with holes."""
import numpy as np
import pybullet as p
import pytest

from workpiece_grasp.core.geometry import make_transform, matrix_from_quat, rotation_angle_deg
from workpiece_grasp_sim import workpieces as wpl

SEEDS = (0, 1, 2)
W, H, T = 0.16, 0.10, 0.002
HOLE_C, HOLE_R, HOLE_N = np.array([0.03, 0.01]), 0.015, 64


def regular_polygon(centre, radius, n):
    a = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    return np.column_stack([centre[0] + radius * np.cos(a), centre[1] + radius * np.sin(a)])


def rectangle(w, h):
    return np.array([[-w / 2, -h / 2], [w / 2, -h / 2], [w / 2, h / 2], [-w / 2, h / 2]])


@pytest.fixture(scope='module')
def holed_plate():
    """A 160 x 100 x 2 mm rectangle with a 64-gon hole of radius 15 mm at (30, 10) mm."""
    return wpl.plate_from_outline(rectangle(W, H), [regular_polygon(HOLE_C, HOLE_R, HOLE_N)], T)


@pytest.fixture(scope='module')
def parts():
    return {(kind, seed): wpl.random_workpiece(np.random.default_rng(seed), kind)
            for kind in wpl.KINDS for seed in SEEDS}


@pytest.fixture
def client():
    cid = p.connect(p.DIRECT)
    p.setGravity(0, 0, -9.81, physicsClientId=cid)
    p.setTimeStep(1.0 / 240.0, physicsClientId=cid)
    plane = p.createCollisionShape(p.GEOM_PLANE, physicsClientId=cid)
    p.createMultiBody(0.0, plane, physicsClientId=cid)
    yield cid
    p.disconnect(cid)


def test_mass_com_inertia_of_rectangle_with_round_hole(holed_plate):
    alpha = 2 * np.pi / HOLE_N
    area_hole = 0.5 * HOLE_N * HOLE_R ** 2 * np.sin(alpha)       # exact for the 64-gon
    polar_hole = area_hole * HOLE_R ** 2 * (2 + np.cos(alpha)) / 6
    area = W * H - area_hole
    com_xy = -area_hole * HOLE_C / area
    # Second moments of the area about the rectangle's centre, then about the com.
    S = np.diag([W ** 3 * H / 12, W * H ** 3 / 12])
    S -= polar_hole / 2 * np.eye(2) + area_hole * np.outer(HOLE_C, HOLE_C)
    S -= area * np.outer(com_xy, com_xy)
    rho = wpl.STEEL_DENSITY
    C = np.zeros((3, 3))
    C[:2, :2], C[2, 2] = rho * T * S, rho * T * area * T ** 2 / 12
    inertia = np.trace(C) * np.eye(3) - C
    wp = holed_plate
    assert wp.mass == pytest.approx(rho * T * area, rel=1e-9)
    assert wp.mass == pytest.approx(wp.areal_density * wp.faces[0].area, rel=1e-9)
    np.testing.assert_allclose(wp.com, [com_xy[0], com_xy[1], T / 2], atol=1e-12)
    np.testing.assert_allclose(wp.inertia, inertia, rtol=1e-9, atol=1e-15)
    assert wp.inertia[0, 1] != 0.0      # the off-centre hole couples x and y


def test_mesh_is_closed_and_wound_outward(parts):
    for wp in parts.values():
        key = np.round(wp.vertices / 1e-9).astype(np.int64)
        _, ids = np.unique(key, axis=0, return_inverse=True)
        tri = ids.ravel()[wp.indices]
        edges = np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]])
        forward = {tuple(e) for e in edges}
        assert len(forward) == len(edges), wp.name        # no directed edge twice
        assert all((b, a) in forward for a, b in forward), wp.name
        a, b, c = (wp.vertices[wp.indices[:, k]] for k in range(3))
        face_normal = np.cross(b - a, c - a)
        assert np.all(np.einsum('ij,ij->i', face_normal, wp.normals[wp.indices[:, 0]]) > 0)
        np.testing.assert_allclose(np.linalg.norm(wp.normals, axis=1), 1.0, atol=1e-12)


def test_top_planes_agree_with_the_mesh(parts):
    rng = np.random.default_rng(7)
    for wp in parts.values():
        q = rng.normal(size=4)
        T_world_part = make_transform(matrix_from_quat(q), rng.uniform(-0.5, 0.5, 3))
        planes = wpl.top_planes(wp, T_world_part)
        assert len(planes) == len(wp.faces) == (2 if wp.kind == 'bent' else 1)
        verts = wp.vertices @ T_world_part[:3, :3].T + T_world_part[:3, 3]
        normals = wp.normals @ T_world_part[:3, :3].T
        for k, plane in enumerate(planes):
            top = wp.vertex_face == k
            assert np.count_nonzero(top) >= 3
            np.testing.assert_allclose(verts[top] @ plane['normal'], plane['offset'], atol=1e-9)
            np.testing.assert_allclose(normals[top], np.tile(plane['normal'], (top.sum(), 1)),
                                       atol=1e-12)
        # Resting, every top surface faces the camera above the table.
        for plane in wpl.top_planes(wp, wpl.resting_transform(wp, 0.4, 0.1, 1.0)):
            assert plane['normal'][2] > 0.3


def test_on_material_inside_holes_outside_and_on_the_sheet(holed_plate, parts):
    wp = holed_plate
    shift = wp.faces[0].T_part_face    # face-local = the rectangle's own frame (bbox centred)
    np.testing.assert_allclose(shift[:3, 3], [0.0, 0.0, T])
    xy = np.array([HOLE_C, HOLE_C + [0.012, 0.0], [0.0, 0.0], [-0.07, -0.04], [0.09, 0.0],
                   [0.0, 0.06], [-0.07, 0.045]])
    np.testing.assert_array_equal(wpl.on_material(wp, 0, xy),
                                  [False, False, True, True, False, False, True])
    for wp in parts.values():
        for k, face in enumerate(wp.faces):
            centres = np.array([h.mean(axis=0) for h in face.holes]).reshape(-1, 2)
            assert not np.any(wpl.on_material(wp, k, centres)), wp.name
            lo, hi = face.outline.min(axis=0), face.outline.max(axis=0)
            assert not np.any(wpl.on_material(wp, k, np.array([lo - 0.001, hi + 0.001])))


def test_edge_distance_on_a_rectangle(holed_plate):
    plain = wpl.plate_from_outline(rectangle(W, H), thickness=T)
    xy = np.array([[0.0, 0.0], [0.07, 0.0], [-0.05, 0.045], [0.09, 0.06], [0.0, -0.06]])
    expected = [0.05, 0.01, 0.005, np.hypot(0.01, 0.01), 0.01]
    np.testing.assert_allclose(wpl.edge_distance(plain, 0, xy), expected, atol=1e-12)
    apothem = HOLE_R * np.cos(np.pi / HOLE_N)
    assert wpl.edge_distance(holed_plate, 0, HOLE_C[None])[0] == pytest.approx(apothem,
                                                                               abs=1e-12)
    seats = wpl.cup_positions(holed_plate, 0, 0.02, 0.002)
    assert len(seats) > 0
    assert np.all(wpl.edge_distance(holed_plate, 0, seats) > 0.02)
    assert np.all(wpl.on_material(holed_plate, 0, seats))


def test_same_seed_same_part_other_seed_other_part():
    for kind in wpl.KINDS:
        a = wpl.random_workpiece(np.random.default_rng(11), kind)
        b = wpl.random_workpiece(np.random.default_rng(11), kind)
        c = wpl.random_workpiece(np.random.default_rng(12), kind)
        assert a.name == b.name and a.kind == b.kind == kind
        np.testing.assert_array_equal(a.vertices, b.vertices)
        np.testing.assert_array_equal(a.indices, b.indices)
        assert a.mass == b.mass and a.rgba == b.rgba
        assert a.vertices.shape != c.vertices.shape or not np.array_equal(a.vertices,
                                                                          c.vertices)


def test_sizes_cup_seat_and_hard_parts():
    hard = 0
    for kind in wpl.KINDS:
        for seed in range(8):
            wp = wpl.random_workpiece(np.random.default_rng(100 + seed), kind)
            assert 0.0015 <= wp.thickness <= 0.003
            assert wp.areal_density == pytest.approx(7850 * wp.thickness)
            extent = np.ptp(wpl.footprint(wp), axis=0)
            assert 0.06 <= extent.min() and extent.max() <= 0.221, (wp.name, extent)
            assert extent.max() >= 0.08, (wp.name, extent)
            for face in wp.faces:
                for hole in face.holes:
                    assert 0.006 - 1e-9 <= np.ptp(hole, axis=0).max() <= 0.040 + 1e-9
            biggest = int(np.argmax([f.area for f in wp.faces]))
            assert len(wpl.cup_positions(wp, biggest)) > 0, wp.name
            centre = wp.faces[biggest].outline.mean(axis=0)[None]
            hard += not (wpl.on_material(wp, biggest, centre)[0]
                         and wpl.edge_distance(wp, biggest, centre)[0] > wpl.CUP_RADIUS)
    assert 0 < hard < 24     # some parts block the centre, not all


def test_bent_parts_have_their_bend_in_range():
    for seed in range(6):
        wp = wpl.make_bent(np.random.default_rng(seed))
        n_a, n_b = (f.T_part_face[:3, 2] for f in wp.faces)
        angle = np.degrees(np.arccos(n_a @ n_b))
        assert 20.0 <= angle <= 70.0
        assert wp.faces[0].bend_edges and wp.faces[1].bend_edges


def test_error_paths(holed_plate):
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError):
        wpl.make_plate(rng, size=(0.05, 0.1))
    with pytest.raises(ValueError):
        wpl.random_workpiece(rng, kind='tube')
    with pytest.raises(ValueError):
        wpl.on_material(holed_plate, 0, np.zeros((3, 3)))
    with pytest.raises(ValueError):
        wpl.edge_distance(holed_plate, 1, np.zeros((3, 2)))
    with pytest.raises(ValueError):
        wpl.top_planes(holed_plate, np.eye(3))
    with pytest.raises(ValueError):
        wpl.resting_transform(holed_plate, np.nan, 0.0, 0.0)
    with pytest.raises(ValueError):
        wpl.plate_from_outline(np.array([[0, 0], [1, 1], [1, 0], [0, 1.0]]) * 0.1)
    with pytest.raises(ValueError):     # a hole sticking out of the sheet
        wpl.plate_from_outline(rectangle(W, H), [regular_polygon([0.075, 0.0], 0.01, 16)])


def world_to_pixel(view, proj, width, height, point):
    clip = (np.asarray(proj).reshape(4, 4).T @ np.asarray(view).reshape(4, 4).T
            @ np.append(point, 1.0))
    ndc = clip[:3] / clip[3]
    return int((ndc[0] + 1) / 2 * width), int((1 - ndc[1]) / 2 * height)


@pytest.mark.parametrize('kind', wpl.KINDS)
def test_spawned_part_rests_and_renders_its_holes(client, kind, holed_plate):
    wp = holed_plate if kind == 'plate' else wpl.random_workpiece(np.random.default_rng(3),
                                                                  kind)
    T_rest = wpl.resting_transform(wp, 0.1, -0.05, 0.7)
    body = wpl.spawn(client, wp, T_rest)
    np.testing.assert_allclose(wpl.part_pose(client, body), T_rest, atol=1e-6)
    for _ in range(240):                # 1 s
        p.stepSimulation(physicsClientId=client)
    T_now = wpl.part_pose(client, body)
    assert np.linalg.norm(T_now[:3, 3] - T_rest[:3, 3]) < 0.002
    assert rotation_angle_deg(T_rest, T_now) < 1.0
    assert p.getDynamicsInfo(body, -1, physicsClientId=client)[0] == pytest.approx(wp.mass)

    width = height = 400
    view = p.computeViewMatrix([0.1, -0.05, 0.45], [0.1, -0.05, 0.0], [0, 1, 0])
    proj = p.computeProjectionMatrixFOV(35.0, 1.0, 0.05, 2.0)
    seg = p.getCameraImage(width, height, view, proj, renderer=p.ER_TINY_RENDERER,
                           physicsClientId=client)[4]
    seg = np.asarray(seg).reshape(height, width)
    face = wp.faces[0]
    T_world_face = T_now @ face.T_part_face
    checked = 0
    for hole in face.holes:
        centre = T_world_face @ np.append(hole.mean(axis=0), [0.0, 1.0])
        u, v = world_to_pixel(view, proj, width, height, centre[:3])
        assert seg[v, u] != body, (wp.name, u, v)
        checked += 1
    seat = wpl.cup_positions(wp, 0)[0]
    u, v = world_to_pixel(view, proj, width, height,
                          (T_world_face @ np.append(seat, [0.0, 1.0]))[:3])
    assert seg[v, u] == body
    assert checked >= 1 or kind != 'plate'


def test_static_body_collides_with_its_exact_mesh(client, holed_plate):
    body = wpl.spawn(client, holed_plate, wpl.resting_transform(holed_plate, 0, 0, 0),
                     static=True)
    hole = np.append(HOLE_C, 0.5)
    hit = p.rayTest(hole.tolist(), [HOLE_C[0], HOLE_C[1], -0.5], physicsClientId=client)[0]
    assert hit[0] != body           # the ray falls through the hole onto the ground plane
    hit = p.rayTest([0.0, 0.0, 0.5], [0.0, 0.0, -0.5], physicsClientId=client)[0]
    assert hit[0] == body and hit[3][2] == pytest.approx(T, abs=1e-6)
