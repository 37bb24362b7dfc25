#!/usr/bin/env python3
"""Checks tools/viewmap_dataset.py against a generated dataset.

    python3 tools/test_viewmap_dataset.py DATASET_DIR

Run by tests/dataset.rs on a freshly generated scenes/quick.toml dataset.
"""

import json
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from viewmap_dataset import ViewmapDataset  # noqa: E402


def main(root):
    with open(os.path.join(root, "manifest.json"), encoding="utf-8") as f:
        manifest = json.load(f)
    config = manifest["config"]
    w, h = config["camera"]["width"], config["camera"]["height"]
    cw, ch = config["render"]["crop_size"]
    for split, entry in manifest["splits"].items():
        views = ViewmapDataset(root, split, "views", use_exr=False)
        crops = ViewmapDataset(root, split, "crops", use_exr=False)
        assert len(views) == entry["counts"]["views"], (split, len(views))
        assert len(crops) == entry["counts"]["crops"], (split, len(crops))
        for ds, key, shape in ((views, "depth", (h, w)), (crops, "height", (ch, cw))):
            for i in range(0, len(ds), max(1, len(ds) // 5)):
                s = ds[i]
                assert s["rgb"].shape == shape + (3,) and s["rgb"].dtype == np.uint8, s["rgb"].shape
                assert s[key].shape == shape and s[key].dtype == np.float32
                assert s["labels"].shape == shape and s["labels"].dtype == np.uint8
                values = set(np.unique(s["labels"]).tolist())
                assert values <= {0, 1, 2, 3, 255}, values
                finite = s[key][np.isfinite(s[key])]
                assert finite.size > 0 and finite.min() >= 0.0
                if key == "depth":
                    assert 0.05 < finite.min() and finite.max() < 5.0, (finite.min(), finite.max())
                else:
                    assert finite.max() < 0.2
    print("viewmap_dataset.py: OK")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
