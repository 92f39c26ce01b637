"""Photo-like test scenes for the segmentation: what an ordinary colour photograph asks of it
and the cell's grey metal does not (issue 3: "works on ordinary photographs ... nothing may
assume the sim's colours").

A ``photo_scene`` is an object of one colour with its own coarse texture (an ellipse, soft
edged) on a table of another colour with a stronger texture, seen through a loose rectangle.
Options make it harder: ``lines`` dark straight lines across the table (tiles, seams, the
edges of other things: what a rim check takes for an outline) and ``shadow``, a soft-edged
shadow over part of the frame. Everything follows from ``seed``.
"""
import cv2
import numpy as np

__all__ = ['photo_scene', 'KINDS']

# The benchmark's kinds: keyword arguments of photo_scene.
KINDS = {
    'textured': {},
    'lines': {'lines': 8, 'texture': 10.0},
    'lines+shadow': {'lines': 8, 'texture': 10.0, 'shadow': True},
}


def photo_scene(seed: int, h: int = 480, w: int = 640, lines: int = 0, texture: float = 25.0,
                shadow: bool = False):
    """(RGB uint8 image, polygon (4 x 2, pixels), truth uint8 255 object / 0 table).

    texture: the table texture's amplitude (grey levels); lines: how many dark lines (3 px,
    40 to 80 levels darker) cross the table, not the object; shadow: a soft shadow (0.45 of
    the light, 25 px edge) over a random half-plane."""
    rng = np.random.default_rng(seed)
    table = rng.uniform(40, 200, 3)
    img = table + texture * cv2.resize(rng.normal(0, 1, (h // 8, w // 8, 3)).astype(np.float32),
                                       (w, h))
    truth = np.zeros((h, w), np.uint8)
    centre = (w // 2 + int(rng.integers(-40, 40)), h // 2 + int(rng.integers(-40, 40)))
    cv2.ellipse(truth, centre, (int(rng.integers(90, 150)), int(rng.integers(70, 120))),
                float(rng.uniform(0, 180)), 0, 360, 255, -1)
    colour = rng.uniform(40, 220, 3)
    while np.abs(colour - table).max() < 40:
        colour = rng.uniform(40, 220, 3)
    object_texture = cv2.resize(rng.normal(0, 1, (h // 16, w // 16, 3)).astype(np.float32),
                                (w, h))
    for _ in range(lines):
        # A line through a random point at a random angle, darker than the table around it.
        x, y = rng.uniform(0, w), rng.uniform(0, h)
        angle = rng.uniform(0, np.pi)
        dx, dy = np.cos(angle) * 2 * w, np.sin(angle) * 2 * w
        layer = np.zeros((h, w), np.uint8)
        cv2.line(layer, (int(x - dx), int(y - dy)), (int(x + dx), int(y + dy)), 255, 3)
        img[layer > 0] -= rng.uniform(40, 80)
    img[truth > 0] = (colour + 20.0 * object_texture)[truth > 0]
    if shadow:
        angle = rng.uniform(0, 2 * np.pi)
        yy, xx = np.mgrid[0:h, 0:w]
        side = (xx - rng.uniform(0.3, 0.7) * w) * np.cos(angle) + \
            (yy - rng.uniform(0.3, 0.7) * h) * np.sin(angle)
        light = 1.0 - 0.55 / (1.0 + np.exp(-side / 8.0))
        img = img * light[..., None]
    img = np.clip(cv2.GaussianBlur(img + rng.normal(0, 3, img.shape), (0, 0), 1.2), 0, 255)
    ys, xs = np.nonzero(truth)
    polygon = np.array([[xs.min() - 30, ys.min() - 30], [xs.max() + 30, ys.min() - 30],
                        [xs.max() + 30, ys.max() + 30], [xs.min() - 30, ys.max() + 30]], float)
    return img.astype(np.uint8), polygon, truth
