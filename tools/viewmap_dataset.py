#!/usr/bin/env python3
"""Read a dataset written by `viewmap generate`, without viewmap.

Needs numpy and Pillow; OpenEXR (the `OpenEXR` package) is optional: with it
depth and height come from the exact float EXR files, without it from the
16-bit PNGs (depth: millimetres, 0 = invalid; height: tenths of a
millimetre, 65535 = invalid), both returned in metres with NaN for invalid.

    from viewmap_dataset import ViewmapDataset
    views = ViewmapDataset("data/quick", split="train", kind="views")
    sample = views[0]   # {"rgb": uint8 HxWx3, "depth": float32 HxW, "labels": uint8 HxW, ...}

ViewmapDataset has __len__ and __getitem__, so it works as a PyTorch map-style
Dataset (wrap it in torch.utils.data.DataLoader); `kind="crops"` yields map
crops with "height" instead of "depth".

    python tools/viewmap_dataset.py data/quick --split train --kind views
"""

import argparse
import json
import os
import sys

import numpy as np
from PIL import Image

try:  # optional
    import OpenEXR  # type: ignore
    import Imath  # type: ignore
except ImportError:  # pragma: no cover
    OpenEXR = None

CLASS_NAMES = ["surface", "remote_control", "keyboard", "model_plane"]
NO_LABEL = 255


def read_png(path):
    """A PNG as a numpy array (uint8 RGB / grey, or uint16 for 16-bit grey)."""
    with Image.open(path) as img:
        if img.mode in ("I;16", "I;16B", "I;16L", "I"):
            return np.array(img, dtype=np.uint32).astype(np.uint16)
        return np.array(img)


def read_exr_y(path):
    """The float channel Y of an EXR file (needs the OpenEXR package)."""
    exr = OpenEXR.InputFile(path)
    window = exr.header()["dataWindow"]
    w, h = window.max.x - window.min.x + 1, window.max.y - window.min.y + 1
    raw = exr.channel("Y", Imath.PixelType(Imath.PixelType.FLOAT))
    return np.frombuffer(raw, dtype=np.float32).reshape(h, w)


def depth_from_png(path):
    mm = read_png(path).astype(np.float32)
    depth = mm / 1000.0
    depth[mm == 0] = np.nan
    return depth


def height_from_png(path):
    v = read_png(path)
    height = v.astype(np.float32) / 10000.0
    height[v == 65535] = np.nan
    return height


class ViewmapDataset:
    """Views or map crops of one split, in manifest order."""

    def __init__(self, root, split="train", kind="views", use_exr=None):
        if kind not in ("views", "crops"):
            raise ValueError("kind must be 'views' or 'crops'")
        self.root = root
        self.kind = kind
        self.use_exr = (OpenEXR is not None) if use_exr is None else use_exr
        with open(os.path.join(root, "manifest.json"), encoding="utf-8") as f:
            self.manifest = json.load(f)
        if self.manifest.get("format_version") != 1:
            raise ValueError("unsupported manifest format_version")
        split_entry = self.manifest["splits"].get(split)
        if split_entry is None:
            raise KeyError(f"split {split!r} not in {sorted(self.manifest['splits'])}")
        self.samples = []
        for scene in split_entry["scenes"]:
            count = scene["views"] if kind == "views" else scene["crops"]
            for i in range(count):
                self.samples.append((scene["name"], i))

    def __len__(self):
        return len(self.samples)

    def __getitem__(self, index):
        scene, i = self.samples[index]
        folder = os.path.join(self.root, scene, self.kind)
        stem = os.path.join(folder, f"{i:06d}")
        sample = {
            "scene": scene,
            "index": i,
            "rgb": read_png(stem + "_rgb.png"),
            "labels": read_png(stem + "_labels.png"),
        }
        if self.kind == "views":
            if self.use_exr:
                sample["depth"] = read_exr_y(stem + "_depth.exr")
            else:
                sample["depth"] = depth_from_png(stem + "_depth.png")
        else:
            if self.use_exr:
                sample["height"] = read_exr_y(stem + "_height.exr")
            else:
                sample["height"] = height_from_png(stem + "_height.png")
        return sample


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("root")
    parser.add_argument("--split", default="train")
    parser.add_argument("--kind", default="views", choices=["views", "crops"])
    args = parser.parse_args(argv)
    ds = ViewmapDataset(args.root, args.split, args.kind)
    print(f"{len(ds)} {args.kind} in split {args.split}")
    if len(ds):
        s = ds[0]
        geo = "depth" if args.kind == "views" else "height"
        print(f"rgb {s['rgb'].shape} {s['rgb'].dtype}, {geo} {s[geo].shape} {s[geo].dtype}, "
              f"labels {s['labels'].shape} {s['labels'].dtype} values {sorted(set(np.unique(s['labels']).tolist()))}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
