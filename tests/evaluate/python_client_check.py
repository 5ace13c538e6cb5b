"""Driven by server_test.cpp (PythonClientGetsTheSameChunks): the Python client against a live
server. Sends the observations in DIR/spec.json with their seeds and writes each chunk to
DIR/actions<i>.bin (float32) for the C++ side to compare with in-process inference; checks
the error replies and runs the example robot loop. Exits non-zero on any failure."""

import argparse
import json
import os
import struct
import subprocess
import sys

import numpy as np


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--port", type=int, required=True)
    p.add_argument("--dir", required=True)
    p.add_argument("--client-dir", required=True)
    args = p.parse_args()
    sys.path.insert(0, args.client_dir)
    import pmp_client
    from pmp_client import PolicyClient, ServerError

    spec = json.load(open(os.path.join(args.dir, "spec.json")))
    client = PolicyClient("127.0.0.1", args.port, timeout=30)
    meta = client.metadata
    assert [c["name"] for c in meta["cameras"]] == ["static", "gripper"], meta["cameras"]
    assert meta["cameras"][0]["inputs"] == ["rgb", "pointmap"], meta["cameras"][0]
    assert (meta["horizon"], meta["action_dim"], meta["state_dim"]) == (4, 8, 8), meta
    assert client.ping() > 0

    for i, s in enumerate(spec):
        cams = {}
        state = None
        for a in s["arrays"]:
            arr = np.fromfile(os.path.join(args.dir, a["file"]), dtype=a["dtype"]).reshape(a["shape"])
            kind, _, cam = a["name"].partition("/")
            if a["name"] == "state":
                state = arr
            else:
                cams.setdefault(cam, {})[kind] = arr
        for cam, c in s["cameras"].items():
            cams[cam]["K"] = np.array(c["K"]).reshape(3, 3)  # nested 3x3, as users pass it
            cams[cam]["camera_to_world"] = np.array(c["camera_to_world"]).reshape(4, 4)
        actions, info = client.act(cams, state=state, instruction=s["instruction"], seed=s["seed"])
        assert actions.shape == (4, 8) and actions.dtype == np.float32, actions.shape
        assert info["seed"] == s["seed"], info
        assert info["timing"]["model_ms"] > 0, info
        actions.tofile(os.path.join(args.dir, f"actions{i}.bin"))

        if i == 0:
            # A wrong shape is a bad_request naming the camera; the connection stays usable.
            bad = {k: dict(v) for k, v in cams.items()}
            bad["static"]["rgb"] = bad["static"]["rgb"][:, :5]
            try:
                client.act(bad, state=state, instruction=s["instruction"], seed=1)
                raise AssertionError("wrong rgb shape accepted")
            except ServerError as e:
                assert e.code == "bad_request" and "camera 'static'" in e.message, e
                assert not e.fatal
            try:
                client.act(cams, state=state, instruction="fly to the moon", seed=1)
                raise AssertionError("unknown instruction accepted")
            except ServerError as e:
                assert e.code == "bad_request" and "vocabulary" in e.message, e

    # Protocol errors on raw frames.
    kind, head, _ = client.send_frame([b"PMPS", struct.pack("<HHIIQ", 9, 1, 2, 0, 0), b"{}"])
    assert kind == pmp_client.ERROR and head["code"] == "unsupported_version", head
    assert head["fatal"]
    kind, head, _ = client.send_frame(
        [pmp_client.PREFIX.pack(b"PMPS", 1, 2, 2, 0, 1 << 40), b"{}"])
    assert kind == pmp_client.ERROR and head["code"] == "too_large", head
    kind, head, _ = client.send_frame([pmp_client.PREFIX.pack(b"PMPS", 1, 1, 3, 0, 0), b"{x}"])
    assert kind == pmp_client.ERROR and head["code"] == "bad_header" and not head["fatal"], head
    assert client.ping() > 0  # same connection, still served
    client.close()

    # The example robot loop runs against the same server.
    loop = subprocess.run(
        [sys.executable, os.path.join(args.client_dir, "example_robot_loop.py"), "--port",
         str(args.port), "--steps", "6", "--execute", "2"],
        capture_output=True, text=True, timeout=120)
    print(loop.stdout, loop.stderr)
    assert loop.returncode == 0, loop.returncode
    chunks = [l for l in loop.stdout.splitlines() if l.startswith("chunk ")]
    assert len(chunks) == 3, loop.stdout  # 6 steps, 2 executed per chunk
    print("python client: ok")


if __name__ == "__main__":
    main()
