"""Shared fixtures of the Python package's tests (run through ctest: python_*).

ctest sets PYTHONPATH to <build>/python and PMP_BINARY to the pmp CLI, which the tests run to
check that Python and C++ agree on the same bytes."""

import json
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

import pmp


def pmp_binary() -> str:
    binary = os.environ.get("PMP_BINARY")
    if not binary:
        pytest.fail("PMP_BINARY is not set: run through ctest, or set it to build/tools/pmp")
    return binary


def run_pmp(*args, check=True) -> subprocess.CompletedProcess:
    """Runs the pmp CLI; fails the test with its output when it exits non-zero."""
    p = subprocess.run([pmp_binary(), *map(str, args)], capture_output=True, text=True)
    if check and p.returncode != 0:
        pytest.fail(f"pmp {' '.join(map(str, args))} exited {p.returncode}:\n{p.stdout}\n"
                    f"{p.stderr}")
    return p


def pmp_inspect_json(path) -> dict:
    return json.loads(run_pmp("inspect", path, "--json").stdout)


def pmp_export(path, episode, stream, out_dir) -> np.ndarray:
    """The stream as `pmp export` writes it (.npy), loaded with NumPy."""
    out = Path(out_dir) / (stream.replace("/", "_") + f"_{episode}.npy")
    run_pmp("export", path, "--episode", episode, "--stream", stream, "--out", out)
    return np.load(out)


@pytest.fixture(scope="session")
def synthetic(tmp_path_factory) -> Path:
    """A small dataset written by C++ (`pmp generate synthetic`): 3 episodes of 12-14 steps,
    cameras static and gripper at 32x24. Read-only: tests that change data copy it."""
    path = tmp_path_factory.mktemp("synthetic") / "ds"
    run_pmp("generate", "synthetic", path, "--episodes", 3, "--steps", 12, "--size", "32x24",
            "--seed", 7)
    return path


@pytest.fixture
def synthetic_copy(synthetic, tmp_path) -> Path:
    """A private copy of the synthetic dataset, to change or corrupt."""
    dst = tmp_path / "ds"
    shutil.copytree(synthetic, dst)
    return dst


def log_record(path, version) -> dict:
    """The JSON body of a format-2 log record (formats/SPEC.md: a header line, then JSON)."""
    text = (Path(path) / "log" / f"v{version:08d}.pmpl").read_bytes()
    return json.loads(text.split(b"\n", 1)[1])


def flip_block_byte(path, stream, episode=0):
    """Flips one byte in the middle of the first block of `stream` of episode `episode` of a
    dataset committed one episode per version (SPEC.md: record N adds episode N - 1 with its
    blocks [file, offset, size, raw, begin, end, crc]; file indices count the files added by
    records 1..N)."""
    files = [f for v in range(1, episode + 2) for f in log_record(path, v)["files"]]
    record = log_record(path, episode + 1)
    file_index, offset, size, _, begin, end, _ = record["episodes"][0]["blocks"][stream][0]
    data = path / "data" / files[file_index]
    raw = bytearray(data.read_bytes())
    raw[offset + size // 2] ^= 0x40
    data.write_bytes(bytes(raw))
    return begin, end
