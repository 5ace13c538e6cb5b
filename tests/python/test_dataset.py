"""Reading from Python: a dataset written by C++ reads with the values the CLI reports."""

import threading

import numpy as np
import pytest

import pmp
from conftest import pmp_export, pmp_inspect_json, run_pmp


def test_streams_and_episodes_match_pmp_inspect(synthetic):
    ds = pmp.Dataset(synthetic)
    info = pmp_inspect_json(synthetic)
    assert len(ds) == info["episodes"] == 3
    assert ds.total_steps == info["total_steps"]
    assert ds.version == info["version"] and ds.versions == info["versions"]
    assert set(ds.streams) == {s["name"] for s in info["streams"]}
    for s in info["streams"]:
        got = ds.streams[s["name"]]
        assert got.dtype == np.dtype(s["dtype"])
        assert list(got.shape) == s["shape"]
        assert (got.codec, got.filter, got.level) == (s["codec"], s["filter"], s["level"])
    listed = info["episode_list"]
    for e, want in zip(ds.episodes, listed):
        assert (e.index, e.key, e.num_steps, len(e)) == (want["index"], want["key"],
                                                        want["num_steps"], want["num_steps"])
        assert e.metadata == want["metadata"]
        assert sorted(e.streams) == want["streams"]
        assert [(s.start, s.end, s.text, s.task) for s in e.language] == [
            (s["start"], s["end"], s["text"], s["task"]) for s in want["language"]]
    cams = {c["name"]: c for c in info["cameras"]}
    k = ds[0].cameras["static"]
    want = cams["static"]["intrinsics"][0]["intrinsics"]
    assert (k.fx, k.fy, k.cx, k.cy, k.width, k.height) == (
        want["fx"], want["fy"], want["cx"], want["cy"], want["width"], want["height"])
    np.testing.assert_array_equal(k.K, [[k.fx, 0, k.cx], [0, k.fy, k.cy], [0, 0, 1]])


def test_inspect_is_pmp_inspect_json(synthetic):
    assert pmp.Dataset(synthetic).inspect() == pmp_inspect_json(synthetic)


def test_read_equals_pmp_export(synthetic, tmp_path):
    ds = pmp.Dataset(synthetic)
    for episode in (0, 2):
        for stream in ("rgb/static", "depth/gripper", "pointmap/static", "actions", "timestamp",
                       "extrinsics/static", "pointmap_valid/static"):
            want = pmp_export(synthetic, episode, stream, tmp_path)
            got = ds.read(episode, stream)
            assert got.dtype == want.dtype and got.shape == want.shape
            assert got.tobytes() == want.tobytes(), (episode, stream)
            by_key = ds.read(ds[episode].key, stream)
            assert by_key.tobytes() == want.tobytes()


def test_slicing_equals_the_whole_read(synthetic):
    ds = pmp.Dataset(synthetic)
    ep = ds["synthetic-7-1"]
    assert ep.index == 1 and ds.episodes["synthetic-7-1"] == ep
    whole = ep.read("depth/static")
    view = ep["depth/static"]
    assert view.shape == whole.shape and view.dtype == np.float32 and len(view) == len(ep)
    np.testing.assert_array_equal(view[3:7], whole[3:7])
    np.testing.assert_array_equal(view[-4:], whole[-4:])
    np.testing.assert_array_equal(view[::3], whole[::3])
    np.testing.assert_array_equal(view[9:2:-2], whole[9:2:-2])
    np.testing.assert_array_equal(view[5], whole[5])
    np.testing.assert_array_equal(view[-1], whole[-1])
    np.testing.assert_array_equal(view[2:6, 1, ::2], whole[2:6, 1, ::2])
    np.testing.assert_array_equal(view[4, 3], whole[4, 3])
    np.testing.assert_array_equal(view[[0, 5, 2]], whole[[0, 5, 2]])
    np.testing.assert_array_equal(np.asarray(view), whole)
    assert view[5:5].shape == (0, 24, 32)
    np.testing.assert_array_equal(ds.read(1, "depth/static", 2, 5), whole[2:5])
    np.testing.assert_array_equal(ds.read(1, "depth/static", -3), whole[-3:])
    with pytest.raises(IndexError):
        view[len(ep)]
    frame = ep.frame(4)
    assert set(frame) == set(ep.streams)
    np.testing.assert_array_equal(frame["depth/static"], whole[4])
    assert frame["timestamp"].shape == ()


def test_episode_sequence(synthetic):
    ds = pmp.Dataset(synthetic)
    keys = ds.episodes.keys()
    assert keys == [f"synthetic-7-{i}" for i in range(3)]
    assert [e.key for e in ds] == keys and [e.key for e in ds.episodes[1:]] == keys[1:]
    assert ds.episodes[-1].index == 2 and ds[-1].index == 2
    assert "synthetic-7-2" in ds and "nope" not in ds
    with pytest.raises(IndexError):
        ds.episodes[3]
    with pytest.raises(KeyError):
        ds["nope"]


def test_versions_open_older_commits(synthetic):
    ds = pmp.Dataset(synthetic)
    assert ds.versions == [1, 2, 3]  # one commit per episode
    first = pmp.Dataset(synthetic, version=1)
    assert first.version == 1 and len(first) == 1
    np.testing.assert_array_equal(first.read(0, "actions"), ds.read(0, "actions"))
    with pytest.raises(pmp.NotFoundError):
        pmp.Dataset(synthetic, version=9)


def test_verify_and_identity(synthetic):
    ds = pmp.Dataset(synthetic)
    assert ds.verify() == [] and ds.verify_index() == []
    run_pmp("verify", synthetic)
    ident = ds.identity()
    assert (ident["version"], ident["episodes"], ident["steps"]) == (3, 3, ds.total_steps)
    assert len(ident["fingerprint"]) == 16
    assert pmp.Dataset(synthetic, version=2).identity()["fingerprint"] != ident["fingerprint"]


def test_threads_read_in_parallel_with_the_same_results(synthetic):
    ds = pmp.Dataset(synthetic)
    want = [ds.read(e, "pointmap/static") for e in range(3)]
    results, errors = {}, []

    def worker(i):
        try:
            for _ in range(20):
                results[i] = ds.read(i % 3, "pointmap/static")
        except Exception as e:  # noqa: BLE001 -- reported below
            errors.append(e)

    threads = [threading.Thread(target=worker, args=(i,)) for i in range(6)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors
    for i, a in results.items():
        np.testing.assert_array_equal(a, want[i % 3])


def test_context_manager_closes(synthetic):
    with pmp.Dataset(synthetic) as ds:
        assert not ds.closed
    assert ds.closed
    with pytest.raises(ValueError, match="closed"):
        ds.read(0, "actions")
