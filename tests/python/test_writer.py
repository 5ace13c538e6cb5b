"""Writing from Python: NumPy -> pmp -> NumPy for every dtype, codec and filter, read back by
Python and by the pmp CLI."""

import numpy as np
import pytest

import pmp
from conftest import pmp_export, pmp_inspect_json, run_pmp

DTYPES = ["uint8", "uint16", "int16", "int32", "int64", "float16", "float32", "float64"]
FILTERS = ["none", "shuffle", "delta", "delta+shuffle"]
# Image codecs: the shapes SPEC.md lets each take (per step).
PNG_SHAPES = [("uint8", (6, 5)), ("uint8", (6, 5, 1)), ("uint8", (6, 5, 3)), ("uint8", (6, 5, 4)),
              ("uint16", (6, 5)), ("uint16", (6, 5, 1))]
JPEG_SHAPES = [("uint8", (16, 16)), ("uint8", (16, 16, 1)), ("uint8", (16, 16, 3))]


def values(dtype, shape, rng):
    """Random values over the dtype's whole range, with its extremes (and for floats NaN,
    +-inf, -0 and a subnormal) among them."""
    dt = np.dtype(dtype)
    if dt.kind in "iu":
        lim = np.iinfo(dt)
        a = rng.integers(lim.min, lim.max, size=shape, dtype=dt, endpoint=True)
        flat = a.reshape(-1)
        flat[:2] = [lim.min, lim.max]
        return a
    a = (rng.standard_normal(shape) * 100).astype(dt)
    flat = a.reshape(-1)
    flat[:5] = [np.nan, np.inf, -np.inf, -0.0, np.finfo(dt).smallest_subnormal]
    return a


def smooth_image(shape, steps, rng):
    """A smooth picture (JPEG keeps it to a few levels)."""
    h, w = shape[:2]
    y, x = np.mgrid[0:h, 0:w]
    out = []
    for t in range(steps):
        base = 128 + 60 * np.sin(x / 5.0 + t) * np.cos(y / 7.0)
        img = np.repeat(base[..., None], shape[2] if len(shape) == 3 else 1, axis=2)
        out.append(img.reshape(shape))
    return np.clip(np.stack(out), 0, 255).astype(np.uint8)


def stream_name(dtype, codec, filt):
    return f"x/{dtype}_{codec}_{filt.replace('+', '-')}"


@pytest.fixture(scope="module")
def every_codec(tmp_path_factory):
    """A dataset with a stream for every (dtype, codec none/zstd/lz4, filter), every PNG and
    JPEG shape; two episodes of 9 steps in chunks of 2-3 steps. Returns (path, data) with
    data[episode key][stream] the arrays written."""
    path = tmp_path_factory.mktemp("writer") / "every"
    rng = np.random.default_rng(1)
    specs = {}
    for dtype in DTYPES:
        for codec in ("none", "zstd", "lz4"):
            for filt in FILTERS:
                specs[stream_name(dtype, codec, filt)] = (dtype, (3, 2), codec, filt)
    for dtype, shape in PNG_SHAPES:
        specs[f"png/{dtype}_{'x'.join(map(str, shape))}"] = (dtype, shape, "png", "none")
    for dtype, shape in JPEG_SHAPES:
        specs[f"jpeg/{dtype}_{'x'.join(map(str, shape))}"] = (dtype, shape, "jpeg", "none")
    data = {}
    with pmp.DatasetWriter(path, chunk_bytes=1500, writer="pytest") as w:
        for name, (dtype, shape, codec, filt) in specs.items():
            info = w.declare_stream(name, dtype, shape, codec=codec, filter=filt,
                                    level=90 if codec == "jpeg" else 3)
            assert info.dtype == np.dtype(dtype) and info.shape == shape
        for e, key in enumerate(["whole", "steps"]):
            arrays = {}
            for name, (dtype, shape, codec, _) in specs.items():
                if codec == "jpeg":
                    arrays[name] = smooth_image(shape, 9, rng)
                else:
                    arrays[name] = values(dtype, (9,) + shape, rng)
            with w.episode(key, metadata={"e": e, "source": "pytest"}) as ep:
                if key == "whole":
                    ep.append(arrays)
                else:  # one step of every stream per call
                    for t in range(9):
                        ep.append({n: a[t] for n, a in arrays.items()})
            data[key] = arrays
    return path, data


def test_round_trip_every_dtype_codec_and_filter(every_codec):
    path, data = every_codec
    ds = pmp.Dataset(path)
    assert ds.verify() == []
    codecs_seen = set()
    for key, arrays in data.items():
        for name, want in arrays.items():
            got = ds.read(key, name)
            assert got.dtype == want.dtype and got.shape == want.shape, name
            info = ds.streams[name]
            codecs_seen.add((info.codec, info.filter, str(info.dtype)))
            if info.codec == "jpeg":
                # Lossy: close to the smooth original.
                assert np.abs(got.astype(int) - want.astype(int)).mean() < 3, name
            else:
                assert got.tobytes() == want.tobytes(), (key, name)  # NaN bits included
    assert {c for c, _, _ in codecs_seen} == {"none", "zstd", "lz4", "png", "jpeg"}
    assert len(codecs_seen) == 8 * 3 * 4 + 2 + 1  # every dtype/codec/filter; png u8 u16; jpeg


def test_several_chunks_and_partial_reads(every_codec):
    path, data = every_codec
    ds = pmp.Dataset(path)
    streams = pmp_inspect_json(path)["streams"]
    blocks = {s["name"]: s["blocks"] for s in streams}
    name = stream_name("float64", "zstd", "shuffle")
    assert blocks[name] > 2 * 2  # more than two chunks per episode
    want = data["steps"][name]
    np.testing.assert_array_equal(ds["steps"][name][1:8], want[1:8])
    np.testing.assert_array_equal(ds["steps"][name][::4], want[::4])


def test_cli_reads_what_python_wrote(every_codec, tmp_path):
    path, data = every_codec
    run_pmp("verify", path)
    info = pmp_inspect_json(path)
    assert info["writer"] == "pytest"
    assert [(e["key"], e["num_steps"], e["metadata"]) for e in info["episode_list"]] == [
        ("whole", 9, {"e": 0, "source": "pytest"}), ("steps", 9, {"e": 1, "source": "pytest"})]
    ds = pmp.Dataset(path)
    for name in [stream_name(d, "zstd", "delta") for d in DTYPES] + [
            stream_name("float32", c, "shuffle") for c in ("none", "lz4")] + [
            "png/uint16_6x5", "png/uint8_6x5x4", "jpeg/uint8_16x16x3"]:
        exported = pmp_export(path, "steps", name, tmp_path)
        assert exported.tobytes() == ds.read("steps", name).tobytes(), name
        if not name.startswith("jpeg"):
            assert exported.tobytes() == data["steps"][name].tobytes(), name


def test_cameras_language_attrs_and_extend(tmp_path):
    path = tmp_path / "ds"
    k = pmp.Intrinsics(fx=50.5, fy=51, cx=15.5, cy=11.5, width=32, height=24)
    with pmp.DatasetWriter(path) as w:
        w.declare_stream("actions", np.float32, (2,))
        w.declare_stream("depth/front", np.float32, (24, 32), filter="shuffle")
        w.set_attrs({"uuid": "abc", "nested": {"a": [1, 2.5, None, True]}})
        w.write_episode("e0", {"actions": np.ones((6, 2)),
                               "depth/front": np.full((6, 24, 32), 0.5)},
                        metadata={"success": np.bool_(True), "n": np.int64(3)},
                        cameras={"front": k},
                        language=[(0, 3, "pick it", "pick"),
                                  {"start": 3, "end": 6, "text": "place it", "task": "place",
                                   "embedding": [0.25, -1.0]}])
        w.declare_stream("state", np.float32, (1,))
    with pmp.DatasetWriter(path) as w:  # a second session adds a stream to episode 0
        assert w.has_episode("e0") and not w.has_episode("e1")
        with w.extend_episode("e0", ["state"]) as ep:
            assert ep.extends == 0
            ep.append("state", np.arange(6, dtype=np.float32)[:, None])
    ds = pmp.Dataset(path)
    assert ds.attrs == {"uuid": "abc", "nested": {"a": [1, 2.5, None, True]}}
    assert ds.identity()["uuid"] == "abc"
    e = ds["e0"]
    assert e.metadata == {"success": True, "n": 3}
    assert e.cameras == {"front": k}
    assert [(s.start, s.end, s.text, s.task) for s in e.language] == [
        (0, 3, "pick it", "pick"), (3, 6, "place it", "place")]
    np.testing.assert_array_equal(e.language[1].embedding, np.float32([0.25, -1.0]))
    np.testing.assert_array_equal(e["state"][:, 0], np.arange(6))
    info = pmp_inspect_json(path)
    assert info["cameras"][0]["intrinsics"][0]["intrinsics"]["fx"] == 50.5
    assert info["episode_list"][0]["streams"] == ["actions", "depth/front", "state"]


def test_resume_and_abandoned_episodes(tmp_path):
    path = tmp_path / "ds"
    with pmp.DatasetWriter(path) as w:
        w.declare_stream("actions", np.float32, (3,))
        w.write_episode("a", {"actions": np.zeros((4, 3))})
        with pytest.raises(RuntimeError, match="boom"):
            with w.episode("b") as ep:
                ep.append({"actions": np.zeros((2, 3))})
                raise RuntimeError("boom")
        assert not w.has_episode("b")  # abandoned: nothing of it is committed
        with w.episode("b") as ep:  # and the key can be written again
            ep.append({"actions": np.ones(3)})
    ds = pmp.Dataset(path)
    assert ds.episodes.keys() == ["a", "b"] and ds["b"].num_steps == 1
    with pmp.DatasetWriter(path) as w:
        assert w.has_episode("a") and w.has_episode("b") and w.num_episodes == 2
        with pytest.raises(pmp.AlreadyExistsError):
            w.episode("a")
        with pytest.raises(pmp.BusyError):
            pmp.DatasetWriter(path)  # one writer at a time
    assert pmp.Dataset(path).version == 2  # the reopened session committed nothing


def test_commit_on_exit_and_close(tmp_path):
    path = tmp_path / "ds"
    w = pmp.DatasetWriter(path, commit_every_episodes=100)
    w.declare_stream("actions", np.float32, (1,))
    w.write_episode("a", {"actions": np.zeros((2, 1))})
    with pytest.raises(pmp.DatasetNotFoundError):
        pmp.Dataset(path)  # finished, but not committed yet
    w.commit()
    assert len(pmp.Dataset(path)) == 1
    w.write_episode("b", {"actions": np.zeros((2, 1))})
    w.close()
    assert w.closed and len(pmp.Dataset(path)) == 2
    with pytest.raises(ValueError, match="closed"):
        w.episode("c")


def test_conversions_and_shape_checks(tmp_path):
    with pmp.DatasetWriter(tmp_path / "ds") as w:
        w.declare_stream("u8", np.uint8, (2,))
        w.declare_stream("f32", "float32", (2,))
        w.declare_stream("t", np.int64)  # a scalar per step
        with w.episode("e") as ep:
            ep.append({"u8": [3, 255], "f32": [1, 2.5], "t": 7})  # lists and Python scalars
            ep.append({"u8": np.array([[1, 2]], np.int64), "f32": np.float64([[0.1, 0.2]]),
                       "t": np.array([8])})
            ep.append({"u8": np.array([True, False]), "f32": np.array([3, 4], np.int32),
                       "t": np.int32(9)})
            with pytest.raises(ValueError, match="do not fit uint8"):
                ep.append({"u8": [256, 0]})
            with pytest.raises(ValueError, match="cannot store float64"):
                ep.append({"u8": [1.5, 0]})
            with pytest.raises(ValueError, match="shape"):
                ep.append({"f32": np.zeros((2, 3))})
            with pytest.raises(ValueError, match="not one of the streams"):
                ep.append({"nope": [1]})
            assert ep.steps == {"u8": 3, "f32": 3, "t": 3}  # failed calls appended nothing
        with pytest.raises(ValueError, match="steps"):
            with w.episode("uneven") as ep:
                ep.append({"u8": [1, 2], "f32": [1, 2]})  # no "t": finish() refuses
        with pytest.raises(ValueError):
            w.declare_stream("rgb/cam", np.float32, (4, 4, 3))  # rgb/<cam> must be uint8
        with pytest.raises(ValueError, match="codec"):
            w.declare_stream("y", np.float32, (1,), codec="gzip")
        with pytest.raises(ValueError, match="dtype"):
            w.declare_stream("z", np.complex64, (1,))
        cycle = {}
        cycle["self"] = cycle
        with pytest.raises(ValueError, match="nested"):
            w.set_attrs(cycle)
        with pytest.raises(ValueError, match="not JSON"):
            w.set_attrs({"when": object()})
    ds = pmp.Dataset(tmp_path / "ds")
    assert ds.episodes.keys() == ["e"]
    np.testing.assert_array_equal(ds.read("e", "u8"), [[3, 255], [1, 2], [1, 0]])
    np.testing.assert_array_equal(ds.read("e", "f32"), np.float32([[1, 2.5], [0.1, 0.2], [3, 4]]))
    np.testing.assert_array_equal(ds.read("e", "t"), [7, 8, 9])


def test_threads_write_episodes_of_one_writer_in_parallel(tmp_path):
    import threading
    rng = np.random.default_rng(3)
    data = {f"t{i}": rng.integers(0, 255, (12, 32, 32, 3), dtype=np.uint8) for i in range(4)}
    errors = []
    with pmp.DatasetWriter(tmp_path / "ds", chunk_bytes=8000) as w:
        w.declare_stream("rgb/cam", np.uint8, (32, 32, 3), codec="png")

        def write(key):
            try:
                with w.episode(key) as ep:
                    for frame in data[key]:  # PNG encoding runs without the GIL
                        ep.append({"rgb/cam": frame})
            except Exception as e:  # noqa: BLE001 -- reported below
                errors.append(e)

        threads = [threading.Thread(target=write, args=(k,)) for k in data]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
    assert not errors
    ds = pmp.Dataset(tmp_path / "ds")
    assert sorted(ds.episodes.keys()) == sorted(data) and ds.verify() == []
    for key, frames in data.items():
        np.testing.assert_array_equal(ds.read(key, "rgb/cam"), frames)
