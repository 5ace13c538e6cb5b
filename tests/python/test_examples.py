"""The example converters (python/examples/): their datasets hold the input's values, resume,
and go through the C++ pipeline (pmp verify, pmp preprocess)."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import pmp
from conftest import pmp_inspect_json, run_pmp

EXAMPLES = Path(__file__).resolve().parents[2] / "python" / "examples"


def run_example(name, *args):
    p = subprocess.run([sys.executable, str(EXAMPLES / name), *map(str, args)],
                       capture_output=True, text=True)
    assert p.returncode == 0, p.stdout + p.stderr
    return p.stdout


def npz_episode(path, steps, seed):
    rng = np.random.default_rng(seed)
    arrays = {"rgb/front": rng.integers(0, 255, (steps, 16, 12, 3), dtype=np.uint8),
              "depth/front": rng.random((steps, 16, 12), dtype=np.float32),
              "actions": rng.standard_normal((steps, 4)).astype(np.float32),
              "timestamp": np.arange(steps, dtype=np.int64) * 50_000_000}
    np.savez(path, metadata=json.dumps({"success": bool(seed % 2)}), **arrays)
    return arrays


def test_npz_to_pmp(tmp_path):
    src = tmp_path / "npz"
    src.mkdir()
    want = {f"ep{i}": npz_episode(src / f"ep{i}.npz", 5 + i, i) for i in range(3)}
    out = tmp_path / "ds"
    assert "3 new" in run_example("npz_to_pmp.py", src, out, "--codec", "actions=lz4")
    ds = pmp.Dataset(out)
    assert ds.episodes.keys() == ["ep0", "ep1", "ep2"]
    assert ds.streams["rgb/front"].codec == "png" and ds.streams["actions"].codec == "lz4"
    assert ds.streams["depth/front"].filter == "shuffle"
    assert ds.streams["timestamp"].filter == "delta"
    for key, arrays in want.items():
        assert ds[key].metadata == {"success": key == "ep1", "source": f"{key}.npz"}
        for name, a in arrays.items():
            np.testing.assert_array_equal(ds.read(key, name), a)
    assert "0 new, 3 already there" in run_example("npz_to_pmp.py", src, out)
    npz_episode(src / "ep3.npz", 4, 3)
    assert "1 new" in run_example("npz_to_pmp.py", src, out)
    run_pmp("verify", out)


def test_hdf5_to_pmp_and_the_cli_pipeline(tmp_path):
    h5py = pytest.importorskip("h5py")
    path = tmp_path / "demos.hdf5"
    rng = np.random.default_rng(0)
    K = np.array([[20.0, 0, 7.5], [0, 20.0, 5.5], [0, 0, 1]])
    want = {}
    with h5py.File(path, "w") as f:
        for i in range(2):
            g = f.create_group(f"data/demo_{i}")
            steps = 6 + i
            want[f"demo_{i}"] = {
                "actions": rng.standard_normal((steps, 7)).astype(np.float32),
                "obs/joint_pos": rng.standard_normal((steps, 7)),  # float64
                "obs/cam_image": rng.integers(0, 255, (steps, 12, 16, 3), dtype=np.uint8),
                "obs/cam_depth": rng.integers(500, 1500, (steps, 12, 16), dtype=np.uint16),
            }
            for name, a in want[f"demo_{i}"].items():
                g.create_dataset(name, data=a)
            g.attrs["success"] = bool(i)
            g.attrs["cam_K"] = K
    out = tmp_path / "ds"
    run_example("hdf5_to_pmp.py", path, out, "--rgb", "obs/cam_image=cam", "--depth",
                "obs/cam_depth=cam")
    ds = pmp.Dataset(out)
    assert set(ds.streams) == {"actions", "obs/joint_pos", "rgb/cam", "depth/cam"}
    assert ds.streams["depth/cam"].attrs == {"depth_scale": 0.001}
    for key, arrays in want.items():
        ep = ds[key]
        assert ep.metadata["success"] == (key == "demo_1")
        np.testing.assert_array_equal(ep.cameras["cam"].K, K)
        np.testing.assert_array_equal(ep["actions"][:], arrays["actions"])
        np.testing.assert_array_equal(ep["obs/joint_pos"][:], arrays["obs/joint_pos"])
        np.testing.assert_array_equal(ep["rgb/cam"][:], arrays["obs/cam_image"])
        np.testing.assert_array_equal(ep["depth/cam"][:], arrays["obs/cam_depth"])
    # The C++ pipeline takes the converted dataset: camera-frame point maps from uint16 depth.
    run_pmp("preprocess", out, "pointmaps", "--frame", "camera")
    ds = pmp.Dataset(out)
    ep = ds["demo_1"]
    points, _ = pmp.unproject(ep["depth/cam"][:], ep.cameras["cam"], depth_scale=0.001)
    assert points.tobytes() == ep["pointmap/cam"][:].tobytes()
    assert pmp_inspect_json(out)["episodes"] == 2
