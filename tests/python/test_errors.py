"""Errors: every failure of the C++ library is a pmp.Error with its message, of the class its
status code names, and a damaged file never crashes the interpreter."""

import numpy as np
import pytest

import pmp
from conftest import flip_block_byte, run_pmp


def test_exception_hierarchy():
    assert issubclass(pmp.CorruptDataError, pmp.FormatError)
    assert issubclass(pmp.FormatError, pmp.Error)
    assert issubclass(pmp.NotFoundError, KeyError) and issubclass(pmp.NotFoundError, pmp.Error)
    assert issubclass(pmp.DatasetNotFoundError, FileNotFoundError)
    assert issubclass(pmp.DatasetNotFoundError, pmp.NotFoundError)
    assert issubclass(pmp.InvalidArgumentError, ValueError)
    assert issubclass(pmp.IoError, OSError)
    assert pmp.CorruptDataError.__module__ == "pmp"


def test_missing_dataset(tmp_path):
    with pytest.raises(pmp.DatasetNotFoundError) as e:
        pmp.Dataset(tmp_path / "nowhere")
    assert "nowhere" in str(e.value) and e.value.code == "not found"
    assert isinstance(e.value, FileNotFoundError) and isinstance(e.value, KeyError)
    # KeyError's quoting is not applied to the message.
    assert not str(e.value).startswith("'")
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileNotFoundError):
        pmp.Dataset(tmp_path / "empty")


def test_missing_stream_and_episode(synthetic):
    ds = pmp.Dataset(synthetic)
    with pytest.raises(KeyError, match="no stream 'rgb/nope'") as e:
        ds.read(0, "rgb/nope")
    assert "rgb/static" in str(e.value)  # the message lists the streams there are
    with pytest.raises(KeyError, match="no stream"):
        ds[0]["rgb/nope"]
    with pytest.raises(KeyError, match="rgb/nope"):
        ds.stream("rgb/nope")
    with pytest.raises(pmp.NotFoundError, match="episode 7 does not exist"):
        ds.read(7, "actions")
    with pytest.raises(pmp.NotFoundError, match="no episode with key 'x'"):
        ds.read("x", "actions")
    with pytest.raises(ValueError, match=r"steps \[5, 99\) outside"):
        ds.read(0, "actions", 5, 99)
    with pytest.raises(ValueError, match="episode must be"):
        ds.read(1.5, "actions")


def test_corrupted_chunk_names_episode_and_stream(synthetic_copy):
    begin, end = flip_block_byte(synthetic_copy, "depth/static", episode=1)
    ds = pmp.Dataset(synthetic_copy)
    np.testing.assert_array_equal(ds.read(0, "depth/static").shape, (12, 24, 32))  # intact
    with pytest.raises(pmp.CorruptDataError) as e:
        ds.read(1, "depth/static", 2, 4)
    msg = str(e.value)
    assert "episode 1 ('synthetic-7-1')" in msg and "stream 'depth/static'" in msg
    assert f"chunk steps [{begin}, {end})" in msg and "checksum mismatch" in msg
    assert e.value.code == "corrupt" and isinstance(e.value, pmp.FormatError)
    with pytest.raises(pmp.CorruptDataError):
        ds[1]["depth/static"][3]
    problems = ds.verify()
    assert len(problems) == 1 and "episode 1 ('synthetic-7-1'), stream 'depth/static'" in (
        problems[0])
    assert run_pmp("verify", synthetic_copy, check=False).returncode == 1  # the CLI agrees


def test_truncated_data_file(synthetic_copy):
    data = next((synthetic_copy / "data").iterdir())
    size = data.stat().st_size
    with open(data, "r+b") as f:
        f.truncate(size // 2)
    ds = pmp.Dataset(synthetic_copy)
    with pytest.raises(pmp.CorruptDataError, match="truncated"):
        ds.read(2, "pointmap/gripper")
    assert any("truncated" in p for p in ds.verify())


def test_damaged_or_newer_index(synthetic_copy):
    log = synthetic_copy / "log" / "v00000003.pmpl"
    raw = log.read_bytes()
    log.write_bytes(raw[:-40] + b"#" + raw[-39:])  # a flipped byte in the JSON body
    with pytest.raises(pmp.CorruptDataError, match="v00000003"):
        pmp.Dataset(synthetic_copy)
    assert pmp.Dataset(synthetic_copy, version=2).version == 2  # older versions still open
    header, body = raw.split(b"\n", 1)
    log.write_bytes(header.replace(b"PMPL 2", b"PMPL 9") + b"\n" + body)
    with pytest.raises(pmp.FormatError, match="newer pmp") as e:
        pmp.Dataset(synthetic_copy)
    assert e.value.code == "unsupported" and not isinstance(e.value, pmp.CorruptDataError)


def test_garbage_files_never_crash(tmp_path):
    """Random bytes in place of every index and data file: errors, never a crash."""
    rng = np.random.default_rng(0)
    path = tmp_path / "ds"
    with pmp.DatasetWriter(path) as w:
        w.declare_stream("actions", np.float32, (4,))
        w.write_episode("a", {"actions": np.zeros((5, 4))})
    for f in [p for p in path.rglob("*") if p.is_file() and p.name != "LOCK"]:
        original = f.read_bytes()
        for trial in range(8):
            raw = bytearray(original)
            for i in rng.integers(0, len(raw), size=3):
                raw[i] = rng.integers(0, 256)
            if trial == 7:
                raw = raw[: len(raw) // 3]
            f.write_bytes(bytes(raw))
            try:
                pmp.Dataset(path).read(0, "actions")
            except pmp.Error:
                pass  # any pmp error is fine; a crash or a non-pmp exception is not
        f.write_bytes(original)
    np.testing.assert_array_equal(pmp.Dataset(path).read(0, "actions"), np.zeros((5, 4)))
