"""A checkerboard calibration target for the sim: a matte white plate with black square tiles,
the tiles an exact mesh of squares (no texture, so the corners are where the geometry puts them).

Board frame (the frame ``T_camera_board`` and ``core.calibration.board_points`` refer to):
origin at the first inner corner (between tiles (0, 0), (1, 0), (0, 1), (1, 1)), x along the
columns, y along the rows, z into the plate, so that a camera in front sees x right and y
down for an upright view (the handedness cv2.findChessboardCorners reports). The tiles' top
faces are the plane z = 0; the white plate lies ``tile_height`` (10 um) behind them, which
keeps the renderer's depth test unambiguous and is far below what calibration resolves.
Tile (i, j) is black where ``i + j`` is even; with an even number of columns of tiles and an
odd number of rows the two outer corner tiles of a diagonal differ in colour, which fixes the
order of the detected corners (``order_corners``).
"""
from dataclasses import dataclass

import cv2
import numpy as np
import pybullet as p

from workpiece_grasp.core.calibration import board_points
from workpiece_grasp.core.geometry import make_transform, quat_from_matrix, transform_points

from .rendering import Material

__all__ = ['Board', 'BOARD_MATERIAL', 'face_up', 'order_corners']

# Matte: no highlights, no mirror glare, no texture; the checker is all the contrast there is.
BOARD_MATERIAL = Material(diffuse=1.0, ks=0.0, shininess=1.0, mirror=0.0, roughness=0.0,
                          texture=0.0)
WHITE = (0.85, 0.85, 0.85, 1.0)
BLACK = (0.06, 0.06, 0.06, 1.0)


@dataclass(frozen=True)
class Board:
    """Checkerboard geometry (metres): ``tiles_x`` x ``tiles_y`` tiles of side ``square``, a
    white ``margin`` around them, a plate ``thickness`` thick."""

    tiles_x: int = 12
    tiles_y: int = 9
    square: float = 0.02
    margin: float = 0.06
    thickness: float = 0.006
    tile_height: float = 1e-5

    def __post_init__(self):
        if self.tiles_x < 3 or self.tiles_y < 3 or (self.tiles_x + self.tiles_y) % 2 == 0:
            raise ValueError('need >= 3 x 3 tiles, one count even and one odd (an unambiguous '
                             'corner order)')
        if min(self.square, self.margin, self.thickness, self.tile_height) <= 0:
            raise ValueError('square, margin, thickness and tile_height must be > 0')

    @property
    def pattern_size(self) -> tuple:
        """Inner corners ``(columns, rows)``, as cv2.findChessboardCorners wants them."""
        return self.tiles_x - 1, self.tiles_y - 1

    def corners(self) -> np.ndarray:
        """Inner corners in the board frame: (columns * rows) x 3 float32, metres, row by row."""
        return board_points(*self.pattern_size, self.square)

    def outline(self, margin=None) -> np.ndarray:
        """The plate's four corners in the board frame (4 x 3, metres, z = 0); with
        ``margin`` (m) given, those of the tiles grown by it instead."""
        margin = self.margin if margin is None else float(margin)
        lo = -self.square - margin
        hx = (self.tiles_x - 1) * self.square + margin
        hy = (self.tiles_y - 1) * self.square + margin
        return np.array([[lo, lo, 0.0], [hx, lo, 0.0], [hx, hy, 0.0], [lo, hy, 0.0]])

    def spawn(self, client, T_world_board) -> tuple:
        """Create the plate and the tiles (static, visual boxes) at ``T_world_board`` (4 x 4);
        returns their body ids ``(plate, tiles)``."""
        T = np.asarray(T_world_board, dtype=float)
        corners = self.outline()
        centre = corners.mean(axis=0)
        size = corners[2, :2] - corners[0, :2]
        half = [size[0] / 2, size[1] / 2, self.thickness / 2]
        plate_centre = centre + [0.0, 0.0, self.tile_height + self.thickness / 2]
        vis = p.createVisualShape(p.GEOM_BOX, halfExtents=half, rgbaColor=WHITE,
                                  specularColor=[0, 0, 0], physicsClientId=client)
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=client)
        plate = self._body(client, T, plate_centre, vis, col)
        # The black tiles: one mesh of their top faces in the plane z = 0 (facing -z, the
        # viewer's side), two triangles per tile.
        s = self.square
        black = [(i, j) for i in range(self.tiles_x) for j in range(self.tiles_y)
                 if (i + j) % 2 == 0]
        quad = np.array([[-1.0, -1.0], [0.0, -1.0], [0.0, 0.0], [-1.0, 0.0]])
        vertices = np.concatenate([np.column_stack([(quad + [i, j]) * s, np.zeros(4)])
                                   for i, j in black])
        indices = (np.arange(len(black))[:, None] * 4
                   + np.array([0, 2, 1, 0, 3, 2])).ravel()
        tiles_vis = p.createVisualShape(p.GEOM_MESH, vertices=vertices.tolist(),
                                        indices=indices.tolist(),
                                        normals=[[0.0, 0.0, -1.0]] * len(vertices),
                                        rgbaColor=BLACK, specularColor=[0, 0, 0],
                                        physicsClientId=client)
        tiles = self._body(client, T, np.zeros(3), tiles_vis, -1)
        return plate, tiles

    @staticmethod
    def _body(client, T_world_board, centre, visual, collision) -> int:
        position = transform_points(T_world_board, np.asarray(centre)[None])[0]
        return p.createMultiBody(0.0, collision, visual, basePosition=position.tolist(),
                                 baseOrientation=quat_from_matrix(T_world_board).tolist(),
                                 physicsClientId=client)


def face_up(position, yaw=0.0, tilt=(0.0, 0.0)) -> np.ndarray:
    """``T_world_board`` of a board lying face up (its z into the plate, i.e. world -z) with
    its first inner corner at ``position`` (m), turned ``yaw`` (rad) about world z and tilted
    by ``tilt`` = (about world x, about world y) radians."""
    cy, sy = np.cos(yaw), np.sin(yaw)
    Rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    ax, ay = tilt
    Rx = np.array([[1.0, 0.0, 0.0], [0.0, np.cos(ax), -np.sin(ax)], [0.0, np.sin(ax), np.cos(ax)]])
    Ry = np.array([[np.cos(ay), 0.0, np.sin(ay)], [0.0, 1.0, 0.0], [-np.sin(ay), 0.0, np.cos(ay)]])
    flip = np.diag([1.0, -1.0, -1.0])
    return make_transform(Ry @ Rx @ Rz @ flip, position)


def order_corners(corners, grey, board: Board) -> np.ndarray:
    """Detected inner corners (N x 2, cv2 order) put into the board frame's order.

    cv2 reports the grid row by row but may start at either end of it (and, for some views,
    run the rows backwards). Rows are made to run so that the grid has the board's handedness
    (x right and y down in the image give a positive cross product), then the grid is turned
    half a turn if the outer tile diagonal before corner 0 is not the black one.
    grey: H x W uint8 image. Returns N x 2 float64.
    """
    cols, rows = board.pattern_size
    grid = np.asarray(corners, dtype=np.float64).reshape(rows, cols, 2)
    ex, ey = grid[0, 1] - grid[0, 0], grid[1, 0] - grid[0, 0]
    if ex[0] * ey[1] - ex[1] * ey[0] < 0:
        grid = grid[:, ::-1]
    first = _outer_tile(grid[0, 0], grid[0, 1], grid[1, 0])
    last = _outer_tile(grid[-1, -1], grid[-1, -2], grid[-2, -1])
    if _sample(grey, first) > _sample(grey, last):
        grid = grid[::-1, ::-1]
    return grid.reshape(-1, 2)


def _outer_tile(corner, along_x, along_y) -> np.ndarray:
    """Image position of the centre of the tile diagonally outside ``corner``."""
    return corner - 0.5 * (along_x - corner) - 0.5 * (along_y - corner)


def _sample(grey, uv) -> float:
    patch = cv2.getRectSubPix(grey, (3, 3), (float(uv[0]), float(uv[1])))
    return float(patch.mean())
