"""`workpiece-grasp segment DIR --out OUT [--method rfc|graphcut|grabcut]`.

Segments every sample of a dataset folder (DESIGN.md: NAME.png or NAME.jpg, NAME.json with
the polygon, optionally NAME_mask.png), writes OUT/NAME_mask.png (255 / 0) with the first
method listed, and prints a Table I style table: each sample's error rate (eq. 7) per method
and time, then the mean, the worst five and the time ratio to GrabCut. ``--tune`` searches the
rfc parameters (K and the others) that minimise the mean error rate on the samples with masks
and writes them to the node's parameter YAML (config/segmentation.yaml).
"""
import json
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import yaml

from workpiece_grasp.core.segmentation import (METHODS, SegmentationParams, error_rate,
                                               segment)

NODE = 'segmentation_node'
DEFAULT_PARAMS = Path(__file__).resolve().parents[2] / 'config' / 'segmentation.yaml'
# Coordinate search of --tune: each parameter in turn over these values, the best kept.
TUNE_GRID = {
    'sigma_psi': [0.5, 0.7, 1.0, 1.5, 2.0],
    'hole_level': [0.05, 0.1, 0.2, 0.3],
    'hole_share': [0.02, 0.05, 0.1, 0.2],
    'hole_margin': [3.0, 9.0, 30.0],
    'hole_arc': [0.0, 90.0, 120.0, 200.0],
    'hole_cover': [0.0, 0.5, 0.6, 0.7],
    'hole_step': [0.0, 6.0, 10.0, 15.0],
    'hole_step_share': [0.03, 0.07, 0.1],
    'hole_soft': [0.0, 4.0, 5.0, 6.0],
    'hole_soft_arc': [0.0, 150.0, 180.0, 240.0],
    'face_level': [0.0, 6.0, 8.0, 12.0],
    'face_hull': [0.5, 0.9, 1.0],
    'face_contrast': [0.0, 2.0, 4.0],
    'bay_share': [0.0, 0.15, 0.25, 0.35],
    'patch_straight': [0.0, 0.7, 0.8, 0.9],
    'patch_thin': [0.0, 6.0, 8.0, 10.0],
    'hole_tint': [0.0, 2.0, 2.5, 3.0, 4.0],
    'face_tint': [0.0, 0.25, 0.35, 0.45],
    'bend_width': [0, 15, 25, 41],
    'surround_overlap': [0.0, 0.1, 0.3],
    'rim_level': [0.0, 3.0, 4.0, 6.0],
    'rim_gap': [0.0, 15.0, 30.0, 60.0],
    'seed_share': [0.01, 0.03, 0.1, 0.3],
    'seed_rim_depth': [0.0, 0.15, 0.25, 0.4],
    'smoothing': [0.0, 1.5, 3.0, 5.0],
    'shading_scale': [0.0, 8.0, 16.0, 32.0],
    'affinity_threshold': [0.0, 0.1, 0.2],
    'k': [0.5, 1.0, 2.0, 4.0, 8.0],
    'seed_core': [0.3, 0.5, 0.7],
    'feature': ['intensity', 'lab'],
}


def add_arguments(parser):
    """Arguments of the sub-command."""
    parser.add_argument('dir', type=Path, help='dataset folder')
    parser.add_argument('--out', type=Path, required=True, help='folder for NAME_mask.png')
    parser.add_argument('--method', default=','.join(METHODS),
                        help=f'comma-separated methods of {", ".join(METHODS)}; the first '
                             'writes the masks (default: all three)')
    parser.add_argument('--params', type=Path, default=DEFAULT_PARAMS,
                        help='parameter YAML of the node (read; written by --tune)')
    parser.add_argument('--tune', action='store_true',
                        help='search the rfc parameters on the samples with masks, write them '
                             'to --params, then segment with them')
    parser.add_argument('--limit', type=int, default=0, help='use the first N samples only')


def load_params(path: Path) -> SegmentationParams:
    """SegmentationParams from a node parameter YAML (defaults when the file is missing)."""
    if not Path(path).is_file():
        return SegmentationParams()
    doc = yaml.safe_load(Path(path).read_text()) or {}
    values = (doc.get(NODE) or {}).get('ros__parameters') or {}
    known = set(SegmentationParams().as_dict())
    return SegmentationParams.from_dict({k: v for k, v in values.items() if k in known})


def write_params(path: Path, params: SegmentationParams, comment: str):
    """Write the node's parameter YAML (doubles as 1.0, DESIGN / STYLE)."""
    values = params.as_dict()
    lines = [f'# {line}' for line in comment.splitlines()]
    lines += [f'{NODE}:', '  ros__parameters:']
    for name, value in values.items():
        text = repr(float(value)) if isinstance(value, float) else (
            str(value) if isinstance(value, int) else value)
        lines.append(f'    {name}: {text}')
    lines.append('    max_image_pixels: 16000000')
    Path(path).write_text('\n'.join(lines) + '\n')


def find_samples(folder: Path):
    """[(name, image path, polygon N x 2, mask path or None)] of a dataset folder, sorted."""
    samples = []
    for meta in sorted(Path(folder).glob('*.json')):
        try:
            doc = json.loads(meta.read_text())
        except (OSError, ValueError):
            continue
        if not isinstance(doc, dict) or 'polygon' not in doc:
            continue
        image = next((meta.with_suffix(s) for s in ('.png', '.jpg') if
                      meta.with_suffix(s).is_file()), None)
        if image is None:
            continue
        mask = meta.with_name(meta.stem + '_mask.png')
        samples.append((meta.stem, image, np.asarray(doc['polygon'], float),
                        mask if mask.is_file() else None))
    return samples


def _load(sample):
    name, image_path, polygon, mask_path = sample
    image = cv2.imread(str(image_path), cv2.IMREAD_COLOR)
    if image is None:
        raise ValueError(f'{image_path}: not an image')
    truth = None if mask_path is None else cv2.imread(str(mask_path), cv2.IMREAD_GRAYSCALE)
    return name, cv2.cvtColor(image, cv2.COLOR_BGR2RGB), polygon, truth


def evaluate(loaded, params, method):
    """[(error or None, seconds, result)] of one method over loaded samples."""
    rows = []
    for _name, image, polygon, truth in loaded:
        t = time.perf_counter()
        result = segment(image, polygon, params, method=method)
        seconds = time.perf_counter() - t
        rows.append((None if truth is None else error_rate(result.mask, truth), seconds,
                     result))
    return rows


def tune(loaded, start: SegmentationParams, log=print) -> SegmentationParams:
    """Coordinate search over TUNE_GRID minimising the mean error rate (rfc, K rule on)."""
    labelled = [s for s in loaded if s[3] is not None]
    if not labelled:
        raise ValueError('tuning needs samples with NAME_mask.png')

    def score(p):
        return float(np.mean([e for e, _, _ in evaluate(labelled, p, 'rfc')]))

    best = start.with_(method='rfc')
    best_err = score(best)
    log(f'tune: start {100 * best_err:.2f} %')
    for name, values in TUNE_GRID.items():
        for value in values:
            if value == getattr(best, name):
                continue
            candidate = best.with_(**{name: value})
            err = score(candidate)
            if err < best_err:
                best, best_err = candidate, err
        log(f'tune: {name} = {getattr(best, name)} -> {100 * best_err:.2f} %')
    return best


def run(args) -> int:
    """Segment the folder, print the table; 0 on success, 2 on bad arguments or data."""
    methods = [m.strip() for m in args.method.split(',') if m.strip()]
    bad = [m for m in methods if m not in METHODS]
    if bad or not methods:
        print(f'unknown method(s) {bad}; choose from {", ".join(METHODS)}', file=sys.stderr)
        return 2
    samples = find_samples(args.dir)
    if args.limit > 0:
        samples = samples[:args.limit]
    if not samples:
        print(f'no samples (NAME.png + NAME.json with "polygon") in {args.dir}',
              file=sys.stderr)
        return 2
    try:
        params = load_params(args.params)
        loaded = [_load(s) for s in samples]
    except (ValueError, yaml.YAMLError) as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 2
    if args.tune:
        try:
            params = tune(loaded, params, log=lambda s: print(s, file=sys.stderr, flush=True))
        except ValueError as exc:
            print(f'error: {exc}', file=sys.stderr)
            return 2
        write_params(args.params, params, f'Tuned by `workpiece-grasp segment --tune` on '
                                          f'{len(loaded)} samples of {args.dir}.')
        print(f'wrote {args.params}', file=sys.stderr)
    args.out.mkdir(parents=True, exist_ok=True)
    table = {m: [] for m in methods}
    for i, sample in enumerate(loaded):
        name = sample[0]
        for m in methods:
            try:
                table[m].append(evaluate([sample], params, m)[0])
            except ValueError as exc:
                print(f'{name}: {m}: {exc}', file=sys.stderr)
                table[m].append((None, float('nan'), None))
        first = table[methods[0]][-1][2]
        if first is not None:
            cv2.imwrite(str(args.out / f'{name}_mask.png'), first.mask.astype(np.uint8) * 255)
        print(f'[{i + 1}/{len(loaded)}] {name}', file=sys.stderr, flush=True)
    print_table([s[0] for s in loaded], table)
    return 0


def print_table(names, table):
    """Table I style: sample, error rate per method, time per method; then a summary."""
    methods = list(table)
    head = f'{"sample":<24}' + ''.join(f'{m + " err %":>14}' for m in methods) + ''.join(
        f'{m + " ms":>14}' for m in methods)
    print(head)
    for i, name in enumerate(names):
        cells = [table[m][i] for m in methods]
        print(f'{name:<24}' + ''.join(
            f'{"-" if c[0] is None else f"{100 * c[0]:.2f}":>14}' for c in cells) + ''.join(
            f'{1e3 * c[1]:>14.0f}' for c in cells))
    print('-' * len(head))
    for m in methods:
        errs = np.array([c[0] for c in table[m] if c[0] is not None])
        times = np.array([c[1] for c in table[m] if np.isfinite(c[1])])
        line = f'{m:<10} samples {len(table[m]):>4}'
        if errs.size:
            worst = np.argsort([-(c[0] if c[0] is not None else -1) for c in table[m]])[:5]
            line += (f'  mean error {100 * errs.mean():6.2f} %'
                     f'  median {100 * np.median(errs):6.2f} %  worst: '
                     + ', '.join(f'{names[j]} {100 * table[m][j][0]:.1f} %'
                                 for j in worst if table[m][j][0] is not None))
        if times.size:
            line += f'  time mean {1e3 * times.mean():.0f} ms, max {1e3 * times.max():.0f} ms'
        print(line)
    if 'grabcut' in table:
        gc = np.array([c[1] for c in table['grabcut']])
        for m in methods:
            if m != 'grabcut':
                ratio = np.array([c[1] for c in table[m]]) / gc
                print(f'time ratio {m} / grabcut: mean {np.nanmean(ratio):.3f}, '
                      f'max {np.nanmax(ratio):.3f}')
