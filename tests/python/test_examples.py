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


def test_npz_to_pmp_reads_per_step_files_with_a_json_sidecar(tmp_path):
    src = tmp_path / "steps"
    ep_dir = src / "run_a"
    ep_dir.mkdir(parents=True)
    rng = np.random.default_rng(5)
    # The streams of npz_episode's episodes, one file per step.
    rgb = rng.integers(0, 255, (4, 16, 12, 3), dtype=np.uint8)
    depth = rng.random((4, 16, 12), dtype=np.float32)
    actions = rng.standard_normal((4, 4)).astype(np.float32)
    for t in range(4):
        np.savez(ep_dir / f"{t:06d}.npz", **{"rgb/front": rgb[t], "depth/front": depth[t],
                                            "actions": actions[t],
                                            "timestamp": np.int64(t * 50_000_000)})
    (ep_dir / "episode.json").write_text(json.dumps({
        "metadata": {"operator": "ana"},
        "cameras": {"front": {"fx": 9.0, "fy": 9.0, "cx": 5.5, "cy": 7.5, "width": 12,
                              "height": 16}},
        "language": [{"start": 0, "end": 4, "text": "push the block", "task": "push"}]}))
    npz_episode(src / "ep_b.npz", 3, 1)  # the per-episode layout beside it
    out = tmp_path / "ds"
    assert "2 new" in run_example("npz_to_pmp.py", src, out)
    ds = pmp.Dataset(out)
    ep = ds["run_a"]
    np.testing.assert_array_equal(ep["rgb/front"][:], rgb)
    np.testing.assert_array_equal(ep["actions"][:], actions)
    assert ep.metadata == {"operator": "ana", "source": "run_a"}
    np.testing.assert_array_equal(ep["depth/front"][:], depth)
    assert ep.cameras["front"].fx == 9.0 and ep.cameras["front"].width == 12
    assert [(s.start, s.end, s.text) for s in ep.language] == [(0, 4, "push the block")]
    # A step with other arrays than the first is refused, naming the file.
    bad = tmp_path / "bad" / "ep"
    bad.mkdir(parents=True)
    np.savez(bad / "000000.npz", actions=actions[0])
    np.savez(bad / "000001.npz", action=actions[1])
    p = subprocess.run([sys.executable, str(EXAMPLES / "npz_to_pmp.py"), str(bad.parent),
                        str(tmp_path / "bad-ds")], capture_output=True, text=True)
    assert p.returncode == 1 and "000001.npz" in p.stderr, p.stderr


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


def lerobot_fixture(root: Path, lengths, fps=10.0):
    """A LeRobot-style dataset (meta/ + per-episode tables, as .npz) written with NumPy: two
    tasks, the second episode switching task half-way; returns its tables."""
    rng = np.random.default_rng(3)
    (root / "meta").mkdir(parents=True)
    (root / "data" / "chunk-000").mkdir(parents=True)
    tasks = ["pick up the cube", "open the drawer"]
    info = {"codebase_version": "v2.1", "fps": fps, "chunks_size": 1000,
            "features": {"action": {"dtype": "float32", "shape": [7]},
                         "observation.state": {"dtype": "float32", "shape": [8]},
                         "observation.images.top": {"dtype": "image", "shape": [12, 16, 3]}}}
    (root / "meta" / "info.json").write_text(json.dumps(info))
    (root / "meta" / "tasks.jsonl").write_text(
        "".join(json.dumps({"task_index": i, "task": t}) + "\n" for i, t in enumerate(tasks)))
    episodes, tables, index = [], [], 0
    for e, n in enumerate(lengths):
        task_index = np.zeros(n, np.int64) if e == 0 else (np.arange(n) >= n // 2).astype(np.int64)
        table = {"action": rng.standard_normal((n, 7)).astype(np.float32),
                 "observation.state": rng.standard_normal((n, 8)).astype(np.float32),
                 "observation.images.top": rng.integers(0, 255, (n, 12, 16, 3), dtype=np.uint8),
                 "timestamp": np.arange(n) / fps, "frame_index": np.arange(n),
                 "episode_index": np.full(n, e), "index": index + np.arange(n),
                 "task_index": task_index}
        index += n
        np.savez(root / "data" / "chunk-000" / f"episode_{e:06d}.npz", **table)
        episodes.append({"episode_index": e, "length": n,
                         "tasks": sorted({tasks[i] for i in task_index})})
        tables.append(table)
    (root / "meta" / "episodes.jsonl").write_text(
        "".join(json.dumps(ep) + "\n" for ep in episodes))
    return tables, tasks


def test_lerobot_to_pmp_maps_the_columns_tasks_and_times(tmp_path):
    src, out = tmp_path / "lerobot", tmp_path / "ds"
    tables, tasks = lerobot_fixture(src, [6, 8])
    assert "2 new" in run_example("lerobot_to_pmp.py", src, out)
    ds = pmp.Dataset(out)
    assert ds.episodes.keys() == ["episode_000000", "episode_000001"]
    assert set(ds.streams) == {"actions", "state", "rgb/top", "timestamp"}
    assert ds.streams["rgb/top"].codec == "png"
    for e, table in enumerate(tables):
        ep = ds[e]
        np.testing.assert_array_equal(ep["actions"][:], table["action"])
        np.testing.assert_array_equal(ep["state"][:], table["observation.state"])
        np.testing.assert_array_equal(ep["rgb/top"][:], table["observation.images.top"])
        np.testing.assert_array_equal(ep["timestamp"][:], np.arange(len(table["action"])) * 100_000_000)
        assert ep.metadata["lerobot_episode_index"] == e and ep.metadata["fps"] == 10.0
    # The second episode's task switch is two segments.
    segments = [(s.start, s.end, s.text) for s in ds[1].language]
    assert segments == [(0, 4, tasks[0]), (4, 8, tasks[1])]
    assert [(s.start, s.end) for s in ds[0].language] == [(0, 6)]
    assert "0 new, 2 already there" in run_example("lerobot_to_pmp.py", src, out)
    run_pmp("verify", out)
    # A table whose length disagrees with meta/episodes.jsonl is refused, naming the file.
    bad = tmp_path / "bad"
    lerobot_fixture(bad, [5])
    (bad / "meta" / "episodes.jsonl").write_text(json.dumps(
        {"episode_index": 0, "length": 7, "tasks": []}) + "\n")
    p = subprocess.run([sys.executable, str(EXAMPLES / "lerobot_to_pmp.py"), str(bad),
                        str(tmp_path / "bad-ds")], capture_output=True, text=True)
    assert p.returncode == 1 and "episode_000000.npz" in p.stderr and "7 frames" in p.stderr
