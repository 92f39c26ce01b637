"""PLY vertex reading and writing (ascii and binary), and the malformed-file errors."""
import numpy as np
import pytest

from workpiece_grasp.core.ply import PlyError, read_ply, write_ply


@pytest.mark.parametrize('binary', [True, False])
def test_round_trip_with_stripe_and_extra_properties(tmp_path, binary):
    rng = np.random.default_rng(0)
    points = rng.normal(0, 0.2, (50, 3))
    stripe = rng.integers(0, 11, 50)
    path = tmp_path / 'c.ply'
    write_ply(path, points, stripe, binary=binary,
              properties={'intensity': rng.random(50).astype(np.float32),
                          'valid': np.ones(50, bool)})
    back, props = read_ply(path)
    assert back.dtype == np.float64 and back.shape == (50, 3)
    assert np.allclose(back, points, atol=1e-7)
    assert props['stripe'].dtype == np.int32 and np.array_equal(props['stripe'], stripe)
    assert set(props) == {'stripe', 'intensity', 'valid'}


def test_empty_cloud_and_foreign_header(tmp_path):
    path = tmp_path / 'e.ply'
    write_ply(path, np.zeros((0, 3)))
    points, props = read_ply(path)
    assert points.shape == (0, 3) and props == {}
    # A big-endian double cloud with faces after the vertices, as other tools write it.
    header = ('ply\nformat binary_big_endian 1.0\ncomment x\nelement vertex 2\n'
              'property double x\nproperty double y\nproperty double z\nproperty uchar red\n'
              'element face 1\nproperty list uchar int vertex_indices\nend_header\n')
    rec = np.array([(1.0, 2.0, 3.0, 7), (4.0, 5.0, 6.0, 9)],
                   dtype=[('x', '>f8'), ('y', '>f8'), ('z', '>f8'), ('red', 'u1')])
    path.write_bytes(header.encode() + rec.tobytes() + b'\x03\x00\x00\x00\x00')
    points, props = read_ply(path)
    assert np.array_equal(points, [[1, 2, 3], [4, 5, 6]]) and list(props['red']) == [7, 9]


@pytest.mark.parametrize('text', [
    b'not a ply\n',
    b'ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\nend_header\n',
    b'ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\n'
    b'property float y\nproperty float z\nend_header\n\x00\x00',
    b'ply\nformat weird 1.0\nend_header\n',
    b'ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\n'
    b'property float z\n',
])
def test_malformed_files(tmp_path, text):
    path = tmp_path / 'bad.ply'
    path.write_bytes(text)
    with pytest.raises(PlyError):
        read_ply(path)
    with pytest.raises(ValueError):
        write_ply(path, np.zeros((3, 2)))
