"""`workpiece-grasp sim-dataset`: seeded scenes of the simulated cell in DESIGN.md's format.

Per scene NAME: ``NAME.png`` (ambient RGB), ``NAME.json`` (the operator's polygon),
``NAME_mask.png`` (255 target, 0 background, 128 ignored: a one-pixel band on the silhouette's
edge, where the blurred image cannot say), ``NAME_stripes.png``, ``NAME_depth.npy`` (float32,
m along optical z, NaN where nothing) and ``NAME_scene.json`` (poses, joints, the target's
true planes, centre of mass, mass). Extra, for the benchmarks: ``NAME_stripe_truth.png``
(which light plane lights each pixel, 255 for none) and ``NAME_instance.png`` (0 nothing,
1 target, 2.. distractors, 200 table, 201 other cell bodies). ``calibration_truth.yaml`` holds the
sim's true camera, light planes and hand-eye in the calibration file's format.

Where capture_node would take an exposure bracket (glare saturating the stripe frame,
``core.stripes.BracketPolicy``'s defaults), the scene also has ``NAME_stripes_short.png`` and
``NAME_ambient_short.png``: the stripe and ambient frames at the shorter exposure, taken after
the others (the first frames and the polygon are those a scene without the bracket gets), and
``exposure_short`` in ``NAME_scene.json`` (null without them).
"""
import json
from pathlib import Path
import sys
import time

import cv2
import numpy as np

from workpiece_grasp.core.calibration import Calibration, save_calibration
from workpiece_grasp.core.stripes import BracketPolicy

__all__ = ['add_arguments', 'run', 'operator_polygon', 'write_scene', 'truth_calibration',
           'ignore_band']


def add_arguments(parser) -> None:
    """Command-line options of `workpiece-grasp sim-dataset`."""
    parser.add_argument('--out', required=True, help='output folder (created)')
    parser.add_argument('--count', type=int, default=10, help='number of scenes (default 10)')
    parser.add_argument('--seed', type=int, default=0, help='seed of the first scene')
    parser.add_argument('--width', type=int, default=None, help='image width (default 1280)')
    parser.add_argument('--height', type=int, default=None, help='image height (default 1024)')
    parser.add_argument('--planes', type=int, default=None,
                        help='light planes of the projector (default from cell.yaml: 9)')
    parser.add_argument('--kind', choices=['plate', 'bent', 'outline'], default=None,
                        help='only targets of this kind (default: all kinds)')


def ignore_band(mask: np.ndarray, width=1) -> np.ndarray:
    """Ground-truth mask image: 255 inside ``mask`` (bool), 0 outside, 128 within ``width``
    pixels of its boundary on either side."""
    m = mask.astype(np.uint8)
    kernel = np.ones((2 * width + 1, 2 * width + 1), np.uint8)
    band = cv2.dilate(m, kernel) != cv2.erode(m, kernel)
    out = np.where(mask, 255, 0).astype(np.uint8)
    out[band] = 128
    return out


def operator_polygon(mask: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A loose polygon around the target, as an operator would click it: the convex hull of
    the silhouette grown by 10 to 45 px, simplified to a few vertices (never cutting in by
    more than the growth), each vertex pushed out from the centre by a random amount, clipped
    to the image. It always encloses the whole silhouette. Returns K x 2 float (x right,
    y down), K >= 3."""
    h, w = mask.shape
    if mask.sum() < 3:
        raise ValueError('target not visible: no polygon')
    margin = float(rng.uniform(10, 45))
    r = int(np.ceil(margin))
    grown = cv2.dilate(mask.astype(np.uint8), cv2.getStructuringElement(
        cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1)))
    ys, xs = np.nonzero(grown)
    hull = cv2.convexHull(np.column_stack([xs, ys]).astype(np.float32))
    approx = cv2.approxPolyDP(hull, rng.uniform(0.2, 0.8) * margin, True).reshape(-1, 2)
    if len(approx) < 3:
        approx = hull.reshape(-1, 2)
    # Pushing a vertex outward along its ray from an inner point only grows the polygon.
    centre = np.column_stack(np.nonzero(mask)[::-1]).mean(axis=0)
    d = approx - centre
    n = np.linalg.norm(d, axis=1, keepdims=True) + 1e-9
    poly = approx + d / n * rng.uniform(0, 25, (len(approx), 1))
    poly[:, 0] = np.clip(poly[:, 0], 0, w - 1)
    poly[:, 1] = np.clip(poly[:, 1], 0, h - 1)
    return np.round(poly, 1)


def truth_calibration(sim) -> Calibration:
    """The sim's true calibration (sensor intrinsics, light planes, hand-eye)."""
    m = sim.camera_model
    return Calibration(width=m.width, height=m.height, K=m.K, D=m.D,
                       light_planes=sim.projector.planes_in_camera(),
                       T_tool0_camera=sim.cell.tool_frames['camera_optical_frame'])


def _instance_image(sim, instance: np.ndarray) -> np.ndarray:
    out = np.zeros(instance.shape, np.uint8)
    out[instance >= 0] = 201
    out[instance == sim.cell.static_bodies['table']] = 200
    out[instance == sim.scene.target.body] = 1
    for k, part in enumerate(sim.scene.distractors):
        out[instance == part.body] = 2 + k
    return out


def write_scene(sim, folder: Path, name: str, rng, bracket=BracketPolicy()) -> dict:
    """Capture the current scene (ambient, then stripes, then the short pair if ``bracket``
    wants one) and write its files; returns the scene record (the ``NAME_scene.json``
    content)."""
    ambient = sim.capture(rng, projector_on=False)
    stripes = sim.capture(rng, projector_on=True)
    target = ambient.instance == sim.scene.target.body
    polygon = operator_polygon(target, rng)
    exposure_short = None
    if bracket.wanted(stripes.image):
        exposure_short = bracket.exposure
        for suffix, on in (('_stripes_short', True), ('_ambient_short', False)):
            frame = sim.capture(rng, projector_on=on, exposure=exposure_short)
            cv2.imwrite(str(folder / f'{name}{suffix}.png'), frame.image[..., ::-1])
    cv2.imwrite(str(folder / f'{name}.png'), ambient.image[..., ::-1])
    cv2.imwrite(str(folder / f'{name}_stripes.png'), stripes.image[..., ::-1])
    cv2.imwrite(str(folder / f'{name}_mask.png'), ignore_band(target))
    cv2.imwrite(str(folder / f'{name}_instance.png'), _instance_image(sim, ambient.instance))
    truth = np.where(stripes.stripe_index >= 0, stripes.stripe_index, 255).astype(np.uint8)
    cv2.imwrite(str(folder / f'{name}_stripe_truth.png'), truth)
    np.save(folder / f'{name}_depth.npy', ambient.depth.astype(np.float32))
    (folder / f'{name}.json').write_text(json.dumps({'polygon': polygon.tolist()}))
    T_tool0 = sim.cell.kinematics['carry_arm'].fk(sim.cell.joints('carry_arm'))
    record = {
        'T_world_tool0': [float(v) for v in T_tool0.ravel()],
        'T_world_camera': [float(v) for v in ambient.T_world_camera.ravel()],
        'joint_positions': ambient.joint_positions,
        'target': sim.target_truth(),
        'seed': int(sim.scene.seed),
        'distractors': [{'kind': d.part.kind, 'name': d.part.name}
                        for d in sim.scene.distractors],
        'lighting': {'lamp': sim.lighting.lamp.tolist(), 'panels': len(sim.lighting.panels)},
        'target_pixels': int(target.sum()),
        'exposure_short': exposure_short,
    }
    (folder / f'{name}_scene.json').write_text(json.dumps(record, indent=1))
    return record


def run(args) -> int:
    """Write ``--count`` scenes from seed ``--seed`` into ``--out``; shows progress."""
    from .scene import SimCell
    if args.count < 1:
        print('sim-dataset: --count must be at least 1', file=sys.stderr)
        return 2
    folder = Path(args.out)
    folder.mkdir(parents=True, exist_ok=True)
    sim = SimCell(seed=args.seed, width=args.width, height=args.height, planes=args.planes)
    try:
        save_calibration(truth_calibration(sim), folder / 'calibration_truth.yaml')
        t0 = time.perf_counter()
        for k in range(args.count):
            seed = args.seed + k
            sim.new_scene(seed, kind=args.kind)
            name = f'scene_{seed:05d}'
            write_scene(sim, folder, name, np.random.default_rng(seed + 10_000))
            elapsed = time.perf_counter() - t0
            eta = elapsed / (k + 1) * (args.count - k - 1)
            print(f'[{k + 1}/{args.count}] {name}: {sim.scene.target.part.kind} target, '
                  f'{len(sim.scene.distractors)} distractors ({elapsed:.1f} s, '
                  f'about {eta:.0f} s left)', flush=True)
    finally:
        sim.close()
    print(f'wrote {args.count} scenes and calibration_truth.yaml to {folder}')
    return 0
