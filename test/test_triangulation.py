"""Triangulation (eq. 10, 14) with distortion removed: synthetic pixels of known 3-D points."""
import cv2
import numpy as np
import pytest

from workpiece_grasp.core.calibration import nominal_light_planes
from workpiece_grasp.core.geometry import invert_transform, make_transform, transform_points
from workpiece_grasp.core.triangulation import (intersect_rays_with_planes,
                                                triangulate_stripe_pixels, undistort_pixels)

K = np.array([[1400.0, 0.0, 639.5], [0.0, 1400.0, 511.5], [0.0, 0.0, 1.0]])
D = np.array([0.035, -0.02, 0.0004, -0.0003, 0.0])
PLANES = nominal_light_planes(0.10, 0.40, 9, np.radians(4.6))


def _points_on_light_planes(rng, n_per_plane=200):
    """Points on each light plane at depths 0.3 to 0.5 m, with their plane index."""
    points, index = [], []
    for i, (a, b, c, d) in enumerate(PLANES):
        y = rng.uniform(-0.15, 0.15, n_per_plane)
        z = rng.uniform(0.30, 0.50, n_per_plane)
        x = (d - b * y - c * z) / a
        points.append(np.column_stack([x, y, z]))
        index.append(np.full(n_per_plane, i))
    return np.concatenate(points), np.concatenate(index)


def _project(points, D_):
    return cv2.projectPoints(points, np.zeros(3), np.zeros(3), K, D_)[0].reshape(-1, 2)


@pytest.mark.parametrize('distortion', [np.zeros(5), D])
def test_pixels_of_points_on_light_planes_triangulate_back_exactly(distortion):
    points, index = _points_on_light_planes(np.random.default_rng(1))
    pixels = _project(points, distortion)
    T = make_transform(np.array([0.1, -0.2, 0.3, 0.9]), [0.5, -0.1, 0.6])
    got = triangulate_stripe_pixels(pixels, index, PLANES, K, distortion, T)
    assert got.points_camera.shape == points.shape
    np.testing.assert_allclose(got.points_camera, points, rtol=0, atol=1e-9)
    np.testing.assert_allclose(got.points_world, transform_points(T, points), atol=1e-9)
    np.testing.assert_array_equal(got.stripe, index)
    np.testing.assert_allclose(transform_points(invert_transform(T), got.points_world),
                               points, atol=1e-9)


def test_undistortion_inverts_projection_to_the_corners():
    v, u = np.mgrid[0:1024:64, 0:1280:64]
    rays_true = np.column_stack([(u.ravel() - 639.5) / 1400, (v.ravel() - 511.5) / 1400])
    pixels = _project(np.column_stack([rays_true, np.ones(len(rays_true))]), D)
    np.testing.assert_allclose(undistort_pixels(pixels, K, D), rays_true, atol=1e-10)


def test_eq14_matches_the_paper_form_without_distortion():
    a, b, c, d = PLANES[2]
    u, v = np.array([[700.0, 300.0]]).T
    z = d / (a * (u - K[0, 2]) / K[0, 0] + b * (v - K[1, 2]) / K[1, 1] + c)
    got = triangulate_stripe_pixels(np.column_stack([u, v]), [2], PLANES, K, None)
    assert got.points_camera[0, 2] == pytest.approx(z[0], rel=1e-12)
    assert got.points_camera[0, 0] == pytest.approx(z[0] * (u[0] - K[0, 2]) / K[0, 0])


def test_rays_in_the_plane_or_behind_the_camera_are_dropped():
    plane = np.array([0.0, 0.0, 1.0, -0.5])        # z = -0.5: behind the camera
    assert np.isnan(intersect_rays_with_planes(np.zeros((1, 2)), plane)).all()
    parallel = np.array([1.0, 0.0, 0.0, 0.1])      # x = 0.1, the ray (0, 0, 1) never meets it
    assert np.isnan(intersect_rays_with_planes(np.zeros((1, 2)), parallel)).all()
    got = triangulate_stripe_pixels([[639.5, 511.5], [900.0, 511.5]], [0, 0],
                                    np.array([parallel]), K, None)
    assert got.points_camera.shape == (1, 3) and got.pixels[0, 0] == 900.0


def test_bad_inputs_raise():
    with pytest.raises(ValueError, match='N x 2'):
        undistort_pixels(np.zeros((3, 3)), K, D)
    with pytest.raises(ValueError, match='K'):
        undistort_pixels(np.zeros((3, 2)), np.eye(2), D)
    with pytest.raises(ValueError, match='stripe indices'):
        triangulate_stripe_pixels(np.zeros((2, 2)), [0], PLANES, K, D)
    with pytest.raises(ValueError, match='0..8'):
        triangulate_stripe_pixels(np.zeros((1, 2)), [9], PLANES, K, D)
    with pytest.raises(ValueError, match='integers'):
        triangulate_stripe_pixels(np.zeros((1, 2)), [0.5], PLANES, K, D)
    with pytest.raises(ValueError, match='4 x 4'):
        triangulate_stripe_pixels(np.zeros((1, 2)), [0], PLANES, K, D, np.eye(3))
    assert undistort_pixels(np.empty((0, 2)), K, D).shape == (0, 2)
