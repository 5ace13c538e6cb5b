"""pmp.Policy: a checkpoint's policy asked with NumPy observations (needs a LibTorch build).

A tiny policy is trained for two steps on a synthetic dataset by `pmp train`; its chunks are
checked for shape, seeding, the two ways of giving a camera (depth with intrinsics and pose, or
the point map pmp.unproject computes from them) and the errors a bad observation raises."""

import math
import subprocess

import numpy as np
import pytest

import pmp
from conftest import run_pmp

try:
    import pmp._pmp_policy  # noqa: F401  (only in a LibTorch build)
except ImportError:
    pytest.skip("this pmp was built without LibTorch: no pmp.Policy", allow_module_level=True)

TINY = ["--set", "policy=tiny-pmp", "--set", "policy.encoder.base_width=4",
        "--set", "policy.backbone.blocks=1", "--set", "policy.backbone.width=32",
        "--set", "policy.backbone.heads=2", "--set", "policy.horizon=4", "--set", "threads=1",
        "--set", "loader.workers=1", "--set", "loader.batch_size=6", "--set", "val_every=0",
        "--set", "steps=2", "--set", "checkpoint_every=2"]


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    root = tmp_path_factory.mktemp("policy")
    ds = root / "ds"
    run_pmp("generate", "synthetic", ds, "--episodes", 3, "--steps", 12, "--size", "32x32",
            "--seed", 1)
    run_pmp("preprocess", ds, "stats")
    run_pmp("train", "--data", ds, "--out", root / "run", *TINY)
    return ds, root / "run"


def observation(ds_path, step=3, ready_pointmaps=False, meta=None):
    """Episode 0's frame `step` of the synthetic dataset as the policy is asked with it."""
    ds = pmp.Dataset(ds_path)
    ep = ds[0]
    cameras = {}
    for cam in ("static", "gripper"):
        depth = ep[f"depth/{cam}"][step]
        pose = ep[f"extrinsics/{cam}"][step]
        c = {"rgb": ep[f"rgb/{cam}"][step]}
        if ready_pointmaps:
            points, _ = pmp.unproject(depth, ep.cameras[cam], pose,
                                      min_depth=meta["min_depth"],
                                      max_depth=meta["max_depth"] or math.inf)
            c["pointmap"] = points
        else:
            c.update(depth=depth, intrinsics=ep.cameras[cam], camera_to_world=pose)
        cameras[cam] = c
    instruction = [s.text for s in ep.language if s.start <= step < s.end][0]
    return {"cameras": cameras, "state": ep["state"][step], "instruction": instruction}


def test_a_checkpoint_answers_with_seeded_chunks_of_its_shape(trained):
    ds, run = trained
    policy = pmp.Policy(run)
    meta = policy.metadata
    assert meta["horizon"] == 4 and meta["action_dim"] == 8
    assert {c["name"] for c in meta["cameras"]} == {"static", "gripper"}
    assert policy.checkpoint["step"] == 2
    assert policy.checkpoint["dataset"]["episodes"] == 3
    obs = observation(ds)
    a = policy.act(obs, seed=3)
    assert a["actions"].shape == (4, 8) and a["actions"].dtype == np.float32
    assert np.isfinite(a["actions"]).all()
    assert a["seed"] == 3 and a["checkpoint_step"] == 2
    assert a["timing"]["model_ms"] > 0
    np.testing.assert_array_equal(policy.act(obs, seed=3)["actions"], a["actions"])
    assert not np.array_equal(policy.act(obs, seed=4)["actions"], a["actions"])
    # The point maps pmp.unproject makes from the same depth, intrinsics and pose are the
    # policy's own: the same chunk, bit for bit.
    ready = observation(ds, ready_pointmaps=True, meta=meta)
    np.testing.assert_array_equal(policy.act(ready, seed=3)["actions"], a["actions"])


def test_bad_observations_and_checkpoints_raise_pmp_errors(trained, tmp_path):
    ds, run = trained
    policy = pmp.Policy(run)
    obs = observation(ds)
    del obs["cameras"]["gripper"]
    with pytest.raises(pmp.InvalidArgumentError, match="gripper"):
        policy.act(obs)
    obs = observation(ds)
    obs["cameras"]["static"]["rgb"] = obs["cameras"]["static"]["rgb"][:, :, :2]
    with pytest.raises(ValueError, match="static"):
        policy.act(obs)
    with pytest.raises(pmp.InvalidArgumentError, match="unknown key 'states'"):
        policy.act({"states": np.zeros(8, np.float32)})
    with pytest.raises(pmp.InvalidArgumentError, match="unknown option"):
        pmp.Policy(run, temprature=0.5)
    with pytest.raises(pmp.Error):
        pmp.Policy(tmp_path / "no-run")
