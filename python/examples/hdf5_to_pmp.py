#!/usr/bin/env python3
"""Converts an HDF5 file of demonstrations (one group per episode) into a pmp dataset.

    PYTHONPATH=build/python /usr/bin/python3 python/examples/hdf5_to_pmp.py FILE.hdf5 OUT
        [--group data] [--rgb agentview_image=agentview ...] [--depth-scale 0.001]

The layout is the one robomimic and many recorders use: FILE/<group>/<episode>/ holds the
episode's datasets, each (T, ...), possibly in subgroups ("obs/joint_pos"). A dataset becomes
the stream of its path inside the episode ("actions", "obs/joint_pos"), except those named by
--rgb SRC=CAM (uint8 (T, H, W, 3) -> rgb/CAM, PNG) and --depth SRC=CAM ((T, H, W) float
metres, or uint16 units of --depth-scale metres -> depth/CAM). The episode group's HDF5
attributes become its metadata; an attribute "<CAM>_K" (3x3, pixels) records the camera's
intrinsics (its size from the image). Needs h5py (Debian: python3-h5py).

(pmp ingest robomimic reads robomimic files in C++, with its conventions; this script is the
starting point for a layout of your own.) Re-running resumes by episode key.
"""

import argparse
import sys
from pathlib import Path

import h5py
import numpy as np

import pmp


def datasets_of(group, prefix=""):
    """{path inside the group: h5py.Dataset}, recursively."""
    out = {}
    for name, item in group.items():
        path = f"{prefix}{name}"
        if isinstance(item, h5py.Dataset):
            out[path] = item
        else:
            out.update(datasets_of(item, path + "/"))
    return out


def json_value(v):
    """An HDF5 attribute as a JSON value."""
    if isinstance(v, bytes):
        return v.decode("utf-8", "replace")
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, np.generic):
        return v.item()
    return v


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("file", type=Path)
    p.add_argument("out", type=Path)
    p.add_argument("--group", default="data", help="group holding one subgroup per episode")
    p.add_argument("--rgb", action="append", default=[], metavar="SRC=CAM")
    p.add_argument("--depth", action="append", default=[], metavar="SRC=CAM")
    p.add_argument("--depth-scale", type=float, default=0.001,
                   help="metres per unit of uint16 depth (default 0.001)")
    args = p.parse_args(argv)
    rename = {src: f"rgb/{cam}" for src, cam in (r.split("=", 1) for r in args.rgb)}
    rename.update({src: f"depth/{cam}" for src, cam in (d.split("=", 1) for d in args.depth)})

    written = 0
    with h5py.File(args.file, "r") as f, pmp.DatasetWriter(args.out,
                                                          writer="hdf5_to_pmp.py") as w:
        episodes = f[args.group]
        for key in sorted(episodes):
            if w.has_episode(key):
                continue
            group = episodes[key]
            arrays = {rename.get(path, path): d[()] for path, d in datasets_of(group).items()}
            codecs = {}
            for name, a in arrays.items():
                if name.startswith("depth/") and a.dtype == np.uint16:
                    codecs[name] = {"attrs": {"depth_scale": args.depth_scale}}
                elif name.startswith("depth/"):
                    arrays[name] = a.astype(np.float32)
            w.declare_streams(arrays, codecs=codecs)
            metadata = {k: json_value(v) for k, v in group.attrs.items() if not k.endswith("_K")}
            metadata["source"] = f"{args.file.name}:{args.group}/{key}"
            cameras = {}
            for name, a in arrays.items():
                cam = name.split("/", 1)[1] if name.startswith(("rgb/", "depth/")) else None
                if cam and f"{cam}_K" in group.attrs:
                    cameras[cam] = pmp.Intrinsics.from_matrix(group.attrs[f"{cam}_K"],
                                                              width=a.shape[2], height=a.shape[1])
            w.write_episode(key, arrays, metadata=metadata, cameras=cameras)
            written += 1
    ds = pmp.Dataset(args.out)
    print(f"{args.out}: {len(ds)} episodes ({written} new), {ds.total_steps} steps, "
          f"streams {', '.join(ds.streams)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
