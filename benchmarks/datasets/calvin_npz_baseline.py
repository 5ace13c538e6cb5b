#!/usr/bin/python3
"""CALVIN-style data loading, timed: the second baseline of `pmp bench loader`.

CALVIN stores one uncompressed .npz per frame (episode_0000042.npz holding every key of that
frame), and its training dataset builds a sample by np.load-ing each frame file of the
window (observation + action chunk) and stacking the keys it needs. This script writes
frames of the same shapes as the C++ benchmark's dataset (static HxWx3 + depth, gripper
hxwx3 + depth, robot_obs 15, rel_actions 7, plus CALVIN's other keys so the files are the
real size), then times samples of `--window` consecutive frames in random order on one
process, exactly that way. Prints one JSON object: {"samples_per_s", "frame_bytes", ...}.

Usage: calvin_npz_baseline.py --dir DIR [--frames N] [--samples N] [--window 10]
       [--static-size 200] [--gripper-size 84]
"""
import argparse
import json
import os
import sys
import time

import numpy as np


def write_frames(directory, frames, static, gripper):
    rng = np.random.default_rng(0)
    os.makedirs(directory, exist_ok=True)
    for i in range(frames):
        path = os.path.join(directory, "episode_%07d.npz" % i)
        if os.path.exists(path):
            continue
        np.savez(path + ".tmp.npz",
                 rgb_static=rng.integers(0, 255, (static, static, 3), dtype=np.uint8),
                 rgb_gripper=rng.integers(0, 255, (gripper, gripper, 3), dtype=np.uint8),
                 rgb_tactile=rng.integers(0, 255, (160, 120, 6), dtype=np.uint8),
                 depth_static=rng.random((static, static), dtype=np.float32),
                 depth_gripper=rng.random((gripper, gripper), dtype=np.float32),
                 depth_tactile=rng.random((160, 120, 2), dtype=np.float32),
                 robot_obs=rng.random(15),
                 scene_obs=rng.random(24),
                 actions=rng.random(7),
                 rel_actions=rng.random(7))
        os.replace(path + ".tmp.npz", path)


def load_sample(directory, start, window):
    # As CALVIN's dataset: every frame of the window from its own file, keys stacked.
    keys = ("rgb_static", "rgb_gripper", "depth_static", "depth_gripper", "robot_obs",
            "rel_actions")
    frames = []
    for i in range(start, start + window):
        with np.load(os.path.join(directory, "episode_%07d.npz" % i)) as f:
            frames.append({k: f[k] for k in keys})
    return {k: np.stack([fr[k] for fr in frames]) for k in keys}


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--dir", required=True)
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--samples", type=int, default=200)
    ap.add_argument("--window", type=int, default=10)
    ap.add_argument("--static-size", type=int, default=200)
    ap.add_argument("--gripper-size", type=int, default=84)
    a = ap.parse_args()
    if a.frames < a.window:
        sys.exit("calvin_npz_baseline: --frames must be >= --window")
    write_frames(a.dir, a.frames, a.static_size, a.gripper_size)
    rng = np.random.default_rng(1)
    starts = rng.integers(0, a.frames - a.window + 1, a.samples)
    load_sample(a.dir, 0, a.window)  # warm the page cache and numpy's imports
    t0 = time.perf_counter()
    nbytes = 0
    for s in starts:
        sample = load_sample(a.dir, int(s), a.window)
        nbytes += sum(v.nbytes for v in sample.values())
    seconds = time.perf_counter() - t0
    frame_bytes = os.path.getsize(os.path.join(a.dir, "episode_0000000.npz"))
    print(json.dumps({"samples_per_s": a.samples / seconds, "samples": a.samples,
                      "seconds": seconds, "window": a.window, "frame_bytes": frame_bytes,
                      "sample_bytes": nbytes / a.samples}))


if __name__ == "__main__":
    main()
