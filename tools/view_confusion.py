# Confusion of `viewmap label` outputs against the label PNGs of test scenes.
# usage: python3 tools/view_confusion.py [--per-scene] OUTROOT SCENE...  (labels of `viewmap label` in
#        OUTROOT/SCENE/views; ground truth from data/viewmap/test/SCENE/views, or $VIEWMAP_DATA/test);
#        --per-scene also prints each scene's remote IoU, precision and recall, its false remotes by true
#        class, and its remote and keyboard instances (with a procedural keyboard's layout)
import os, sys, numpy as np
from PIL import Image
from pathlib import Path
import json
args = sys.argv[1:]
per_scene = '--per-scene' in args
args = [a for a in args if a != '--per-scene']
out, scenes = Path(args[0]), args[1:]
C = np.zeros((4, 4), np.int64)
small = []
for sc in scenes:
    gt_dir = Path(os.environ.get('VIEWMAP_DATA', 'data/viewmap')) / 'test' / sc / 'views'
    before = C.copy()
    for lp in sorted(gt_dir.glob('*_labels.png')):
        gt = np.array(Image.open(lp)).astype(np.int64)
        pr = np.array(Image.open(out / sc / 'views' / lp.name)).astype(np.int64)
        m = gt < 4
        c = np.bincount(gt[m] * 4 + pr[m], minlength=16).reshape(4, 4)
        C += c
        n_remote = c[1].sum()
        if n_remote > 0:
            iou = c[1, 1] / (c[1].sum() + c[:, 1].sum() - c[1, 1])
            small.append((n_remote, iou))
    if per_scene:
        d = C - before
        tp, fn, fp = d[1, 1], d[1].sum() - d[1, 1], d[:, 1].sum() - d[1, 1]
        objects = json.load(open(gt_dir.parent / 'scene.json'))['objects']
        def named(o):  # a procedural keyboard's layout, where the scene records it
            layout = o.get('asset', {}).get('params', {}).get('layout')
            return o['instance'] + (f' ({layout})' if layout else '')
        remotes = [named(o) for o in objects if o['class_id'] == 1]
        keyboards = [named(o) for o in objects if o['class_id'] == 2]
        print(f'{sc} remote IoU {tp / max(tp + fn + fp, 1):.3f} precision {tp / max(tp + fp, 1):.3f} '
              f'recall {tp / max(tp + fn, 1):.3f} pixels {tp + fn} false {fp} (keyboard {d[2, 1]}, table {d[0, 1]}, '
              f'plane {d[3, 1]}) remotes {", ".join(remotes)}; keyboards {", ".join(keyboards)}')
if C.sum() == 0:
    sys.exit(f'no labelled views found (ground truth under {gt_dir.parent.parent}, predictions under {out})')
iou = np.diag(C) / (C.sum(0) + C.sum(1) - np.diag(C))
print('rows gt, cols predicted (surface remote keyboard plane)')
print(C)
print('IoU', np.round(iou, 3), 'mean', round(iou.mean(), 3))
print('remote recall', C[1, 1] / C[1].sum(), 'false remotes from keyboard', C[2, 1], 'from table', C[0, 1])
s = np.array(small).reshape(-1, 2)
for lo, hi in [(0, 500), (500, 4000), (4000, 1e9)]:
    sel = (s[:, 0] >= lo) & (s[:, 0] < hi)
    if sel.any():
        print(f'views with remote {lo}-{hi} px: {sel.sum()}, mean IoU {s[sel, 1].mean():.3f}')
