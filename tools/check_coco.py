#!/usr/bin/env python3
"""Check a COCO annotations file written by `viewmap generate --export coco`
or `viewmap render --export coco` with pycocotools, independently of
viewmap: every mask decodes to exactly the pixels of its instance in the
image's instances.png, its area and box are pycocotools' own, its category
is the class of those pixels in labels.png, and every instance in an image
has an annotation.

    python3 tools/check_coco.py data/quick/coco_train_views.json [...]

Needs numpy, Pillow and pycocotools. Prints a line per file; exits 1 on
the first mismatch.
"""
import json
import os
import sys

import numpy as np
from PIL import Image
from pycocotools import mask as mask_utils


def check(path):
    coco = json.load(open(path))
    root = os.path.dirname(os.path.abspath(path))
    by_image = {}
    for a in coco["annotations"]:
        by_image.setdefault(a["image_id"], []).append(a)
    categories = {c["id"] for c in coco["categories"]}
    masks = 0
    for img in coco["images"]:
        rgb = os.path.join(root, img["file_name"])
        stem = rgb[: -len("_rgb.png")]
        instances = np.array(Image.open(stem + "_instances.png")).astype(np.int64)
        labels = np.array(Image.open(stem + "_labels.png"))
        h, w = instances.shape
        assert (img["width"], img["height"]) == (w, h), img
        assert Image.open(rgb).size == (w, h), img
        seen = set()
        for a in by_image.get(img["id"], []):
            seg = a["segmentation"]
            rle = mask_utils.frPyObjects(seg, seg["size"][0], seg["size"][1])
            m = mask_utils.decode(rle).astype(bool)
            truth = instances == a["viewmap_instance"]
            if not np.array_equal(m, truth):
                sys.exit(f"{path}: image {img['file_name']} instance {a['viewmap_instance']}: mask differs in {int((m != truth).sum())} pixels")
            assert int(mask_utils.area(rle)) == a["area"] == int(truth.sum()), a["id"]
            assert [round(v) for v in mask_utils.toBbox(rle)] == a["bbox"], (a["bbox"], mask_utils.toBbox(rle))
            cls = set(np.unique(labels[truth]).tolist())
            assert cls == {a["category_id"]} and a["category_id"] in categories, (cls, a["category_id"])
            seen.add(a["viewmap_instance"])
            masks += 1
        present = set(np.unique(instances).tolist()) - {0}
        assert present == seen, (img["file_name"], present, seen)
    print(f"{path}: {len(coco['images'])} images, {masks} masks decode to their instances exactly")


if __name__ == "__main__":
    for p in sys.argv[1:]:
        check(p)
