#!/usr/bin/env python3
"""A robot control loop against `pmp serve`: ask for a chunk, execute it, repeat.

    pmp serve --checkpoint runs/tiny --port 7321 &
    python3 example_robot_loop.py --port 7321 --steps 50

The "robot" here is a stand-in that renders a flat floor seen by each of the policy's cameras
(replace `FakeRobot` with your drivers). The loop shows what a deployment needs: the
metadata decides what to send, depth goes as uint16 millimetres with its scale, intrinsics and
camera pose go with every frame (a wrist camera moves), and the chunk is executed open-loop
for `--execute` steps before asking again (receding horizon).
"""

import argparse
import time

import numpy as np

from pmp_client import PolicyClient


class FakeRobot:
    """Cameras looking down at a floor 1 m away, and a state that integrates the actions."""

    def __init__(self, metadata, seed=0):
        self.rng = np.random.default_rng(seed)
        self.cameras = metadata["cameras"]
        self.state = np.zeros(metadata["state_dim"], np.float32)

    def observe(self):
        frames = {}
        for cam in self.cameras:
            h, w = cam["height"], cam["width"]
            K = np.array([[w, 0, (w - 1) / 2], [0, w, (h - 1) / 2], [0, 0, 1]], np.float64)
            pose = np.eye(4)
            pose[2, 3] = 1.0  # camera 1 m above the world origin, looking along +z (OpenCV)
            depth_mm = np.full((h, w), 1000, np.uint16) + self.rng.integers(0, 5, (h, w),
                                                                            dtype=np.uint16)
            rgb = self.rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
            frames[cam["name"]] = {"rgb": rgb, "depth": depth_mm, "depth_scale": 0.001,
                                   "K": K, "camera_to_world": pose}
        return frames, self.state.copy()

    def execute(self, action):
        n = min(len(self.state), len(action))
        self.state[:n] += 0.01 * action[:n]


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--port", type=int, default=7321)
    p.add_argument("--token", default=None)
    p.add_argument("--steps", type=int, default=20, help="control steps to run")
    p.add_argument("--execute", type=int, default=0,
                   help="actions executed per chunk (default: the whole chunk)")
    p.add_argument("--instruction", default=None,
                   help="instruction text (default: the first of the policy's vocabulary)")
    p.add_argument("--hz", type=float, default=0, help="control rate; 0: as fast as possible")
    args = p.parse_args()

    with PolicyClient(args.host, args.port, token=args.token) as policy:
        meta = policy.metadata
        print(f"policy: {meta['variant']}, cameras "
              f"{[(c['name'], c['height'], c['width'], c['inputs']) for c in meta['cameras']]}, "
              f"chunk {meta['horizon']} x {meta['action_dim']}")
        instruction = args.instruction
        if instruction is None and meta["language"]["vocabulary"]:
            instruction = meta["language"]["vocabulary"][0]
        embedding = None
        if meta["language"]["mode"] == "stored":  # a real robot sends its sentence embedding
            embedding = np.zeros(meta["language"]["dim"], np.float32)
        robot = FakeRobot(meta)
        execute = args.execute or meta["horizon"]
        step, chunk_index = 0, 0
        while step < args.steps:
            frames, state = robot.observe()
            actions, info = policy.act(frames, state=state if meta["state_dim"] else None,
                                       instruction=instruction, embedding=embedding,
                                       seed=chunk_index)
            t = info["timing"]
            print(f"chunk {chunk_index}: round trip {info['round_trip_ms']:.2f} ms "
                  f"(model {t.get('model_ms', 0):.2f} ms), first action "
                  f"{np.array2string(actions[0], precision=3)}")
            for a in actions[:execute]:
                robot.execute(a)
                step += 1
                if args.hz > 0:
                    time.sleep(1.0 / args.hz)
                if step >= args.steps:
                    break
            chunk_index += 1


if __name__ == "__main__":
    main()
