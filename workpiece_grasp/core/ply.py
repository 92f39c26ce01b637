"""Point clouds to and from PLY files (vertex elements only).

Reads ``ascii`` and ``binary_little_endian`` (and ``binary_big_endian``) PLY with float or
double ``x``, ``y``, ``z`` and any other scalar vertex properties (for example an int
``stripe``); list properties and other elements (faces) are skipped when they come after the
vertices and refused when they come before. Writes ``binary_little_endian`` by default:
float32 ``x``, ``y``, ``z`` then int32 ``stripe`` when given. Units are the caller's (the
project writes metres in ``world``).
"""
from pathlib import Path

import numpy as np

__all__ = ['PlyError', 'read_ply', 'write_ply']

_TYPES = {  # PLY scalar type name: numpy dtype code
    'char': 'i1', 'int8': 'i1', 'uchar': 'u1', 'uint8': 'u1',
    'short': 'i2', 'int16': 'i2', 'ushort': 'u2', 'uint16': 'u2',
    'int': 'i4', 'int32': 'i4', 'uint': 'u4', 'uint32': 'u4',
    'float': 'f4', 'float32': 'f4', 'double': 'f8', 'float64': 'f8',
}
_FORMATS = {'ascii': None, 'binary_little_endian': '<', 'binary_big_endian': '>'}


class PlyError(ValueError):
    """A file that is not a PLY point cloud this module can read: the text says why."""


def write_ply(path, points, stripe=None, binary=True, properties=None):
    """Write ``points`` (N x 3, metres) as PLY vertices.

    ``stripe`` (N,) integers, if given, become an int32 property ``stripe``; ``properties``
    maps further names to (N,) arrays (written with their own dtype: float32, float64,
    int32, uint8, ...). Coordinates are stored as float32. ``binary`` False writes ascii.
    Raises ValueError on shapes that do not match.
    """
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f'points must be N x 3, got shape {points.shape}')
    n = points.shape[0]
    columns = [('x', points[:, 0].astype('f4')), ('y', points[:, 1].astype('f4')),
               ('z', points[:, 2].astype('f4'))]
    if stripe is not None:
        columns.append(('stripe', np.asarray(stripe).astype('i4').ravel()))
    for name, values in (properties or {}).items():
        values = np.asarray(values).ravel()
        if values.dtype.kind == 'b':
            values = values.astype('u1')
        columns.append((name, values))
    names = {'f4': 'float', 'f8': 'double', 'i1': 'char', 'u1': 'uchar', 'i2': 'short',
             'u2': 'ushort', 'i4': 'int', 'u4': 'uint'}
    header_props = []
    for name, values in columns:
        if values.shape[0] != n:
            raise ValueError(f'property {name!r} has {values.shape[0]} values for {n} points')
        code = values.dtype.str[1:]
        if code not in names:
            values = values.astype('f8' if values.dtype.kind == 'f' else 'i4')
            code = values.dtype.str[1:]
        header_props.append((name, names[code], values))
    fmt = 'binary_little_endian' if binary else 'ascii'
    header = ['ply', f'format {fmt} 1.0', 'comment written by workpiece_grasp',
              f'element vertex {n}']
    header += [f'property {type_name} {name}' for name, type_name, _ in header_props]
    header.append('end_header')
    rec = np.empty(n, dtype=[(name, '<' + v.dtype.str[1:]) for name, _, v in header_props])
    for name, _, values in header_props:
        rec[name] = values
    with open(Path(path), 'wb') as f:
        f.write(('\n'.join(header) + '\n').encode('ascii'))
        if binary:
            f.write(rec.tobytes())
        elif n:
            fmts = ['%.9g' if v.dtype.kind == 'f' else '%d' for _, _, v in header_props]
            np.savetxt(f, rec, fmt=' '.join(fmts))


def _parse_header(f):
    """Return (format, elements) with elements a list of (name, count, [(prop, type)])."""
    if f.readline().strip() != b'ply':
        raise PlyError('not a PLY file (no "ply" magic line)')
    fmt, elements = None, []
    while True:
        line = f.readline()
        if not line:
            raise PlyError('PLY header has no end_header')
        words = line.decode('ascii', errors='replace').split()
        if not words or words[0] in ('comment', 'obj_info'):
            continue
        if words[0] == 'end_header':
            break
        if words[0] == 'format' and len(words) >= 2:
            if words[1] not in _FORMATS:
                raise PlyError(f'unsupported PLY format {words[1]!r}')
            fmt = words[1]
        elif words[0] == 'element' and len(words) == 3:
            elements.append((words[1], int(words[2]), []))
        elif words[0] == 'property' and elements:
            if words[1] == 'list':
                elements[-1][2].append((words[-1], 'list'))
            elif len(words) == 3 and words[1] in _TYPES:
                elements[-1][2].append((words[2], _TYPES[words[1]]))
            else:
                raise PlyError(f'unsupported PLY property line {line.strip()!r}')
        else:
            raise PlyError(f'unexpected PLY header line {line.strip()!r}')
    if fmt is None:
        raise PlyError('PLY header has no format line')
    return fmt, elements


def read_ply(path):
    """Read the vertices of a PLY file.

    Returns ``(points, props)``: points (N x 3, float64) from ``x``, ``y``, ``z``; props a
    dict of every other scalar vertex property as an (N,) array of its stored dtype (for
    example ``props['stripe']`` int32). Raises PlyError (a ValueError) for a malformed file,
    missing coordinates, list properties on the vertices or another element before them.
    """
    with open(Path(path), 'rb') as f:
        fmt, elements = _parse_header(f)
        if not elements or elements[0][0] != 'vertex':
            raise PlyError('PLY file does not start with a vertex element')
        _, n, props = elements[0]
        if any(t == 'list' for _, t in props):
            raise PlyError('list properties on PLY vertices are not supported')
        names = [name for name, _ in props]
        missing = [c for c in 'xyz' if c not in names]
        if missing:
            raise PlyError(f'PLY vertices lack properties {missing}')
        order = _FORMATS[fmt]
        if order is None:
            dtype = np.dtype([(name, t) for name, t in props])
            rows = [f.readline() for _ in range(n)]
            if n and not rows[-1]:
                raise PlyError(f'PLY file ends before its {n} vertices')
            try:
                table = np.loadtxt(rows, dtype=np.float64, ndmin=2) if n else \
                    np.empty((0, len(props)))
            except ValueError as exc:
                raise PlyError(f'bad ascii PLY vertex data: {exc}') from exc
            if table.shape[1] < len(props):
                raise PlyError(f'ascii PLY rows have {table.shape[1]} values, '
                               f'header declares {len(props)}')
            rec = np.empty(n, dtype=dtype)
            for i, name in enumerate(names):
                rec[name] = table[:, i]
        else:
            dtype = np.dtype([(name, order + t) for name, t in props])
            data = f.read(dtype.itemsize * n)
            if len(data) < dtype.itemsize * n:
                raise PlyError(f'PLY file ends before its {n} vertices '
                               f'({len(data)} of {dtype.itemsize * n} bytes)')
            rec = np.frombuffer(data, dtype=dtype, count=n)
    points = np.column_stack([rec['x'], rec['y'], rec['z']]).astype(np.float64)
    extra = {name: rec[name].astype(rec.dtype[name].newbyteorder('='))
             for name in names if name not in ('x', 'y', 'z')}
    return points, extra
