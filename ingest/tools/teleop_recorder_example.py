#!/usr/bin/env python3
"""Reference writer of the teleop log layout that `pmp ingest teleop` reads (ingest/TELEOP_LOG.md).

Copy `EpisodeRecorder` into a lab's recorder: call `leader()`, `follower()`, `gripper()`,
`ee_pose()` and `frame()` as samples arrive (each with its own capture time in nanoseconds),
then `close()`. Needs only the Python standard library and NumPy (PNG files are written with
zlib, so no OpenCV or Pillow is required).

Run as a script it writes a synthetic log, e.g. for tests and benchmarks:

    python3 teleop_recorder_example.py OUT --episodes 4 --seconds 10 --width 640 --height 480
"""

import argparse
import json
import math
import os
import struct
import zlib

import numpy as np


def write_png(path, image, level=1):
    """Writes uint8 [H,W,3] RGB or uint16 [H,W] grey as a PNG (filter 0, zlib `level`)."""
    image = np.ascontiguousarray(image)
    if image.dtype == np.uint8 and image.ndim == 3 and image.shape[2] == 3:
        depth, colour, rows = 8, 2, image
    elif image.dtype == np.uint16 and image.ndim == 2:
        depth, colour, rows = 16, 0, image.astype(">u2")  # PNG stores 16-bit big-endian
    else:
        raise ValueError("expected uint8 [H,W,3] or uint16 [H,W], got %s %s" % (image.dtype, image.shape))
    h, w = image.shape[:2]
    raw = rows.reshape(h, -1).view(np.uint8)
    data = np.hstack([np.zeros((h, 1), np.uint8), raw]).tobytes()  # filter byte 0 per row

    def chunk(kind, payload):
        return (struct.pack(">I", len(payload)) + kind + payload +
                struct.pack(">I", zlib.crc32(kind + payload) & 0xFFFFFFFF))

    header = struct.pack(">IIBBBBB", w, h, depth, colour, 0, 0, 0)
    with open(path, "wb") as f:
        f.write(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) +
                chunk(b"IDAT", zlib.compress(data, level)) + chunk(b"IEND", b""))


class EpisodeRecorder:
    """Writes one episode folder. Times are int nanoseconds of the machine that took them."""

    def __init__(self, folder, robot, joint_names, language, task="", machines=None):
        self.folder = folder
        os.makedirs(folder, exist_ok=True)
        self.meta = {"robot": robot, "joint_names": list(joint_names), "language": language,
                     "task": task, "success": None}
        if machines:  # {"camera_pc": {"clock_offset_ns": 0, "streams": ["cam_left"]}}
            self.meta["machines"] = machines
        self.joints = list(joint_names)
        self.files = {}
        self.cameras = {}

    def _log(self, stream, columns, t_ns, values):
        f = self.files.get(stream)
        if f is None:
            f = self.files[stream] = open(os.path.join(self.folder, stream + ".csv"), "w")
            f.write("t_ns," + ",".join(columns) + "\n")
        f.write("%d,%s\n" % (t_ns, ",".join(repr(float(v)) for v in values)))

    def leader(self, t_ns, q):
        """Leader arm joint positions (the command: actions)."""
        self._log("leader", self.joints, t_ns, q)

    def follower(self, t_ns, q):
        """Follower arm joint positions (the state)."""
        self._log("follower", self.joints, t_ns, q)

    def gripper(self, arm, t_ns, width):
        """arm: "leader" or "follower"; width in metres (or the gripper's own command unit)."""
        self._log(arm + "_gripper", ["width"], t_ns, [width])

    def ee_pose(self, t_ns, xyz, quat_wxyz):
        """Follower end-effector pose in the robot base frame (metres, unit quaternion)."""
        self._log("ee_pose", ["x", "y", "z", "qw", "qx", "qy", "qz"], t_ns, list(xyz) + list(quat_wxyz))

    def add_camera(self, name, width, height, K, distortion=None, camera_to_base=None,
                   hand_eye=None, depth_scale=None):
        """camera_to_base (static) or hand_eye (wrist): 4x4 nested lists, OpenCV camera axes."""
        folder = os.path.join(self.folder, "cameras", name)
        os.makedirs(os.path.join(folder, "color"), exist_ok=True)
        info = {"width": width, "height": height, "K": K}
        if distortion is not None:
            info["distortion"] = {"model": "plumb_bob", "coeffs": list(distortion)}
        if camera_to_base is not None:
            info["camera_to_base"] = camera_to_base
        if hand_eye is not None:
            info["hand_eye"] = hand_eye
        if depth_scale is not None:
            info["depth_scale"] = depth_scale
            os.makedirs(os.path.join(folder, "depth"), exist_ok=True)
        with open(os.path.join(folder, "camera.json"), "w") as f:
            json.dump(info, f, indent=2)
        index = open(os.path.join(folder, "frames.csv"), "w")
        index.write("t_ns,color,depth\n" if depth_scale is not None else "t_ns,color\n")
        self.cameras[name] = {"folder": folder, "index": index, "count": 0,
                              "depth": depth_scale is not None}

    def frame(self, name, t_ns, rgb, depth=None):
        """rgb: uint8 [H,W,3]; depth: uint16 [H,W] in units of the camera's depth_scale."""
        cam = self.cameras[name]
        stem = "%06d" % cam["count"]
        cam["count"] += 1
        write_png(os.path.join(cam["folder"], "color", stem + ".png"), rgb)
        row = "%d,color/%s.png" % (t_ns, stem)
        if cam["depth"]:
            write_png(os.path.join(cam["folder"], "depth", stem + ".png"), depth)
            row += ",depth/%s.png" % stem
        cam["index"].write(row + "\n")

    def close(self, success=None):
        self.meta["success"] = success
        with open(os.path.join(self.folder, "meta.json"), "w") as f:
            json.dump(self.meta, f, indent=2)
        for f in self.files.values():
            f.close()
        for cam in self.cameras.values():
            cam["index"].close()


# --- Synthetic log -------------------------------------------------------------------------

def quat_z(angle):
    return [math.cos(angle / 2), 0.0, 0.0, math.sin(angle / 2)]


def synthetic_episode(folder, index, seconds, width, height, cameras, fps, joint_hz, jitter_ms):
    rng = np.random.default_rng(index)
    joints = ["joint%d" % (j + 1) for j in range(7)]
    rec = EpisodeRecorder(folder, "franka_panda", joints, "pick up the red block", "pick_block",
                          machines={"camera_pc": {"clock_offset_ns": 0,
                                                  "streams": ["cam_wrist"] + ["cam_%d" % c for c in range(1, cameras)]}})
    t0 = 1_700_000_000_000_000_000 + index * 100_000_000_000
    n = int(seconds * joint_hz) + 1
    for i in range(n):
        t = t0 + int(i * 1e9 / joint_hz)
        q = [0.3 * math.sin(0.5 * i / joint_hz + j) for j in range(7)]
        rec.leader(t, q)
        rec.follower(t + 2_000_000, [0.98 * v for v in q])
        rec.gripper("leader", t, 0.04 * (1 + math.cos(i / joint_hz)) / 2)
        rec.gripper("follower", t, 0.039 * (1 + math.cos(i / joint_hz)) / 2)
        rec.ee_pose(t, [0.4 + 0.05 * math.sin(i / joint_hz), 0.0, 0.3], quat_z(0.2 * i / joint_hz))
    f = 0.9 * width
    K = [[f, 0, (width - 1) / 2], [0, f, (height - 1) / 2], [0, 0, 1]]
    names = ["cam_wrist"] + ["cam_%d" % c for c in range(1, cameras)]
    for c, name in enumerate(names):
        if c == 0:
            rec.add_camera(name, width, height, K, distortion=[0.05, -0.02, 0, 0, 0],
                           hand_eye=[[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0.05], [0, 0, 0, 1]],
                           depth_scale=0.001)
        else:
            rec.add_camera(name, width, height, K,
                           camera_to_base=[[1, 0, 0, 0.5 * c], [0, -1, 0, 0], [0, 0, -1, 1.2], [0, 0, 0, 1]],
                           depth_scale=0.001)
    yy, xx = np.mgrid[0:height, 0:width]
    frames = int(seconds * fps)
    for k in range(frames):
        for c, name in enumerate(names):
            t = t0 + 20_000_000 + int(k * 1e9 / fps) + int(rng.uniform(-jitter_ms, jitter_ms) * 1e6)
            cx = (k * 4 + 50 * c) % width
            square = (np.abs(xx - cx) < 40) & (np.abs(yy - height // 2) < 40)
            rgb = np.empty((height, width, 3), np.uint8)
            rgb[..., 0] = (xx * 255 // max(1, width - 1)).astype(np.uint8)
            rgb[..., 1] = (yy * 255 // max(1, height - 1)).astype(np.uint8)
            rgb[..., 2] = 80 + 40 * c
            rgb[square] = (220, 30, 30)
            rgb ^= rng.integers(0, 4, size=rgb.shape, dtype=np.uint8)  # sensor noise
            depth = (800 + 2 * yy + np.where(square, -200, 0)).astype(np.uint16)
            depth[(xx + yy + k) % 97 == 0] = 0  # holes
            rec.frame(name, t, rgb, depth)
    rec.close(success=True)


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("out", help="log folder to create (one sub-folder per episode)")
    p.add_argument("--episodes", type=int, default=2)
    p.add_argument("--seconds", type=float, default=2.0, help="length of each episode")
    p.add_argument("--width", type=int, default=640)
    p.add_argument("--height", type=int, default=480)
    p.add_argument("--cameras", type=int, default=2, help="cameras (the first is on the wrist)")
    p.add_argument("--fps", type=float, default=30.0)
    p.add_argument("--joint-hz", type=float, default=100.0)
    p.add_argument("--jitter-ms", type=float, default=2.0)
    a = p.parse_args()
    for e in range(a.episodes):
        synthetic_episode(os.path.join(a.out, "episode_%04d" % e), e, a.seconds, a.width, a.height,
                          a.cameras, a.fps, a.joint_hz, a.jitter_ms)
    print("wrote %d episodes to %s" % (a.episodes, a.out))


if __name__ == "__main__":
    main()
