"""Preprocessing from Python equals the C++ operations behind `pmp preprocess`: point maps,
FPS clouds, FPS+KNN patches and depth filling, compared on what the CLI wrote."""

import shutil

import numpy as np
import pytest

import pmp
from conftest import run_pmp


@pytest.fixture(scope="module")
def depth_only(tmp_path_factory):
    """A C++-written synthetic dataset without point maps (2 episodes, 32x24)."""
    path = tmp_path_factory.mktemp("pre") / "ds"
    run_pmp("generate", "synthetic", path, "--episodes", 2, "--steps", 6, "--size", "32x24",
            "--no-pointmaps", "--seed", 3)
    return path


def test_unproject_equals_pmp_preprocess_pointmaps(depth_only, tmp_path):
    path = tmp_path / "ds"
    shutil.copytree(depth_only, path)
    assert "pointmap/static" not in pmp.Dataset(path).streams
    run_pmp("preprocess", path, "pointmaps")
    ds = pmp.Dataset(path)
    for ep in ds:
        for cam in ("static", "gripper"):
            depth = ep.read(f"depth/{cam}")  # float32 (T, H, W), metres
            poses = ep.read(f"extrinsics/{cam}")  # (T, 4, 4) camera-to-world
            points, valid = pmp.unproject(depth, ep.cameras[cam], poses)
            assert points.dtype == np.float32 and points.shape == depth.shape + (3,)
            stored = ep.read(f"pointmap/{cam}")
            assert points.tobytes() == stored.tobytes(), (ep.index, cam)
            assert valid.tobytes() == ep.read(f"pointmap_valid/{cam}").tobytes()
            assert valid.all() and (points != 0).any()  # no holes in synthetic depth
            # One frame at a time, with the matrix K, gives the same points.
            p5, v5 = pmp.unproject(depth[5], ep.cameras[cam].K, poses[5])
            np.testing.assert_array_equal(p5, stored[5])


def test_unproject_options_equal_the_cli(depth_only, tmp_path):
    path = tmp_path / "ds"
    shutil.copytree(depth_only, path)
    run_pmp("preprocess", path, "pointmaps", "--cameras", "static", "--max-depth", "1.1",
            "--min-depth", "0.3", "--box", "-0.5,-0.5,-0.1,0.5,0.5,1", "--dtype", "float16",
            "--size", "16x12")
    ds = pmp.Dataset(path)
    ep = ds[1]
    depth = pmp.resize_nearest(ep.read("depth/static"), 16, 12)
    np.testing.assert_array_equal(depth, ep.read("depth/static_16x12"))
    k = pmp.rescale_intrinsics(ep.cameras["static"], 16, 12)
    assert k == ep.cameras["static_16x12"]
    points, valid = pmp.unproject(depth, k, ep.read("extrinsics/static"), min_depth=0.3,
                                  max_depth=1.1, box=((-0.5, -0.5, -0.1), (0.5, 0.5, 1)),
                                  dtype="float16")
    assert points.dtype == np.float16
    assert points.tobytes() == ep.read("pointmap/static_16x12").tobytes()
    assert valid.tobytes() == ep.read("pointmap_valid/static_16x12").tobytes()
    full, _ = pmp.unproject(depth, k, ep.read("extrinsics/static"))
    assert (full != 0).any(axis=-1).sum() > (points != 0).any(axis=-1).sum()  # options masked


def test_unproject_formula_and_uint16():
    k = pmp.Intrinsics(fx=10, fy=20, cx=1.5, cy=0.5, width=4, height=2)
    depth_mm = np.array([[1000, 2000, 0, 500], [1500, 1000, 1000, 65535]], np.uint16)
    pose = np.eye(4)
    pose[:3, 3] = [1, 2, 3]
    points, valid = pmp.unproject(depth_mm, k, pose, depth_scale=0.001, max_depth=10)
    v, u = np.mgrid[0:2, 0:4]
    z = depth_mm * 0.001
    want = np.stack([(u - 1.5) * z / 10 + 1, (v - 0.5) * z / 20 + 2, z + 3], -1)
    mask = (depth_mm > 0) & (z <= 10)
    np.testing.assert_array_equal(valid, mask.astype(np.uint8))
    np.testing.assert_allclose(points[mask], want[mask], rtol=1e-6)
    assert (points[~mask] == 0).all()
    with pytest.raises(ValueError, match="intrinsics are for 4x2"):
        pmp.unproject(np.zeros((3, 4), np.float32), k)
    with pytest.raises(ValueError, match=">= 1 pixel"):
        pmp.resize_nearest(np.zeros((1, 0, 4), np.uint8), 2, 2)  # nothing to take pixels from


@pytest.fixture(scope="module")
def with_clouds(depth_only, tmp_path_factory):
    """The dataset with point maps, `pointcloud` (64 points) and patches (8 centres, k 5), all
    written by the CLI."""
    path = tmp_path_factory.mktemp("clouds") / "ds"
    shutil.copytree(depth_only, path)
    run_pmp("preprocess", path, "pointmaps")
    run_pmp("preprocess", path, "pointcloud", "--points", 64)
    run_pmp("preprocess", path, "patches", "--centers", 8, "--k", 5)
    return path


def fused_cloud(ep, t):
    """SPEC of the fused cloud (preprocess/sampling.hpp): the valid pixels of each camera's
    point map, cameras sorted by name, pixels in row-major order."""
    parts = []
    for cam in ("gripper", "static"):
        pts = ep[f"pointmap/{cam}"][t].reshape(-1, 3)
        parts.append(pts[ep[f"pointmap_valid/{cam}"][t].reshape(-1) == 1])
    return np.concatenate(parts)


def test_fps_and_knn_equal_pmp_preprocess_clouds(with_clouds):
    ds = pmp.Dataset(with_clouds)
    for ep in ds:
        for t in (0, 4):
            cloud = fused_cloud(ep, t)
            assert len(cloud) > 64
            idx = pmp.fps(cloud, 64)
            np.testing.assert_array_equal(cloud[idx], ep["pointcloud"][t])
            centres = cloud[pmp.fps(cloud, 8)]
            np.testing.assert_array_equal(centres, ep["patch_centers"][t])
            nn = pmp.knn(cloud, centres, 5)
            np.testing.assert_array_equal(cloud[nn] - centres[:, None], ep["patches"][t])


def test_fps_is_farthest_first_and_backends_agree():
    rng = np.random.default_rng(5)
    pts = rng.standard_normal((400, 3)).astype(np.float32)
    idx = pmp.fps(pts, 40, start_index=7)
    assert idx.dtype == np.int64 and idx.shape == (40,) and idx[0] == 7
    assert len(set(idx.tolist())) == 40
    np.testing.assert_array_equal(idx, pmp.fps(pts, 40, start_index=7, backend="pcl"))
    p = pts.astype(np.float64)
    for i in range(1, 40):
        d = np.min(((p[:, None] - p[idx[:i]][None]) ** 2).sum(-1), axis=1)
        assert d[idx[i]] >= d.max() * (1 - 1e-5)  # the farthest from those chosen before
    with pytest.raises(ValueError):
        pmp.fps(pts, 401)
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        pmp.fps(pts[:, :2], 4)


def test_knn_nearest_first_and_backends_agree():
    rng = np.random.default_rng(6)
    pts = rng.standard_normal((300, 3)).astype(np.float32)
    queries = np.concatenate([pts[:5], rng.standard_normal((20, 3)).astype(np.float32)])
    nn = pmp.knn(pts, queries, 6)
    assert nn.shape == (25, 6) and nn.dtype == np.int64
    np.testing.assert_array_equal(nn[:5, 0], np.arange(5))  # a query that is a point finds it
    np.testing.assert_array_equal(nn, pmp.knn(pts, queries, 6, backend="pcl"))
    d = ((queries[:, None].astype(np.float64) - pts[None]) ** 2).sum(-1)
    want = np.sort(d, axis=1)[:, :6]
    np.testing.assert_allclose(np.take_along_axis(d, nn, 1), want, rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError):
        pmp.knn(pts, queries, 301)


def test_fill_depth_equals_pmp_preprocess_fill_depth(tmp_path):
    rng = np.random.default_rng(8)
    h, w, steps = 20, 24, 3
    y, x = np.mgrid[0:h, 0:w]
    depth = np.stack([1 + 0.02 * x + 0.01 * y + 0.1 * t for t in range(steps)]).astype(np.float32)
    rgb = np.zeros((steps, h, w, 3), np.uint8)
    rgb[:, :, : w // 2] = (200, 30, 30)  # a colour edge down the middle
    holes = rng.random(depth.shape) < 0.15
    depth[holes] = 0
    depth[0, 3, 4] = np.nan
    path = tmp_path / "ds"
    with pmp.DatasetWriter(path) as wr:
        wr.declare_stream("depth/cam", np.float32, (h, w), filter="shuffle")
        wr.declare_stream("rgb/cam", np.uint8, (h, w, 3), codec="png")
        wr.write_episode("e", {"depth/cam": depth, "rgb/cam": rgb})
    run_pmp("preprocess", path, "fill-depth", "--sigma", 12)
    stored = pmp.Dataset(path).read("e", "depth_filled/cam")
    for t in range(steps):
        filled = pmp.fill_depth(depth[t], rgb[t], sigma=12)
        assert filled.tobytes() == stored[t].tobytes(), t
        ok = np.isfinite(depth[t]) & (depth[t] > 0)
        np.testing.assert_array_equal(filled[ok], depth[t][ok])  # valid pixels unchanged
        assert (filled[~ok] > 0).all()
        nearest = pmp.fill_depth(depth[t], method="nearest")
        np.testing.assert_array_equal(nearest[ok], depth[t][ok])
        assert (nearest[~ok] > 0).all()
