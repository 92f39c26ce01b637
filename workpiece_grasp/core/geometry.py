"""Rigid transforms and quaternions (numpy, SI units).

Conventions: homogeneous transforms are 4 x 4 float64 arrays; ``T_a_b`` maps coordinates in
frame ``b`` to frame ``a`` (``p_a = T_a_b @ p_b``). Quaternions are ``[x, y, z, w]`` like
geometry_msgs and PyBullet.
"""
import numpy as np

__all__ = ['quat_from_matrix', 'matrix_from_quat', 'make_transform', 'invert_transform',
           'transform_points', 'rotation_angle_deg', 'look_at_rotation']


def matrix_from_quat(q) -> np.ndarray:
    """Return the 3 x 3 rotation of quaternion ``q = [x, y, z, w]`` (normalised first)."""
    x, y, z, w = np.asarray(q, dtype=float) / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def quat_from_matrix(R) -> np.ndarray:
    """Return the unit quaternion ``[x, y, z, w]`` (w >= 0) of a 3 x 3 rotation matrix."""
    R = np.asarray(R, dtype=float)[:3, :3]
    t = np.trace(R)
    if t > 0:
        s = 2.0 * np.sqrt(t + 1.0)
        q = [(R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s, s / 4]
    else:
        i = int(np.argmax(np.diag(R)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(1.0 + R[i, i] - R[j, j] - R[k, k])
        q = [0.0, 0.0, 0.0, (R[k, j] - R[j, k]) / s]
        q[i] = s / 4
        q[j] = (R[j, i] + R[i, j]) / s
        q[k] = (R[k, i] + R[i, k]) / s
    q = np.asarray(q)
    q /= np.linalg.norm(q)
    return -q if q[3] < 0 else q


def make_transform(R=None, t=None) -> np.ndarray:
    """4 x 4 transform from a 3 x 3 rotation (or a quaternion [x, y, z, w]) and a 3-vector."""
    T = np.eye(4)
    if R is not None:
        R = np.asarray(R, dtype=float)
        T[:3, :3] = matrix_from_quat(R) if R.shape == (4,) else R
    if t is not None:
        T[:3, 3] = np.asarray(t, dtype=float)
    return T


def invert_transform(T) -> np.ndarray:
    """Inverse of a rigid 4 x 4 transform."""
    T = np.asarray(T, dtype=float)
    Ti = np.eye(4)
    Ti[:3, :3] = T[:3, :3].T
    Ti[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return Ti


def transform_points(T, points) -> np.ndarray:
    """Apply transform ``T`` (4 x 4) to points (N x 3); returns N x 3 float64."""
    points = np.asarray(points, dtype=float)
    return points @ T[:3, :3].T + T[:3, 3]


def rotation_angle_deg(R_a, R_b) -> float:
    """Angle in degrees of the relative rotation between two 3 x 3 rotations."""
    R = np.asarray(R_a)[:3, :3].T @ np.asarray(R_b)[:3, :3]
    return float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1.0, 1.0))))


def look_at_rotation(forward, up_hint) -> np.ndarray:
    """Rotation whose z axis is ``forward`` and whose -y axis is as close to ``up_hint`` as
    possible: the REP 103 optical frame (z forward, x right, y down) of a camera looking along
    ``forward``. Raises ValueError when the two are parallel."""
    z = np.asarray(forward, dtype=float)
    z = z / np.linalg.norm(z)
    x = np.cross(z, np.asarray(up_hint, dtype=float))
    n = np.linalg.norm(x)
    if n < 1e-9:
        raise ValueError('look_at_rotation: forward and up_hint are parallel')
    x /= n
    y = np.cross(z, x)
    return np.column_stack([x, y, z])
