"""pmp.Loader: batches are the dataset's values, deterministic in the seed, resumable from
state(), sharded by rank; errors become pmp exceptions."""

import json
import shutil

import numpy as np
import pytest

import pmp
from conftest import flip_block_byte, run_pmp

CONFIG = {"observations": ["rgb/static", "pointmap/static", "state"], "action": "actions",
          "action_chunk": 4, "batch_size": 8, "workers": 2, "epochs": 1, "seed": 3}


def batches(path, config=CONFIG, state=None):
    with pmp.Loader(path, config, state=state) as loader:
        out, states = [], []
        for b in loader:
            out.append(b)
            states.append(loader.state())
    return out, states


def same(a, b):
    assert a.keys() == b.keys()
    for k in a:
        if isinstance(a[k], np.ndarray):
            assert a[k].dtype == b[k].dtype and a[k].tobytes() == b[k].tobytes(), k
        else:
            assert a[k] == b[k], k


def pairs(bs):
    return [(int(e), int(t)) for b in bs for e, t in zip(b["episode"], b["step"])]


def test_batches_hold_the_dataset_values(synthetic):
    ds = pmp.Dataset(synthetic)
    bs, _ = batches(synthetic)
    everything = {(e.index, t) for e in ds for t in range(len(e))}
    assert sorted(pairs(bs)) == sorted(everything)  # one epoch: every step once
    assert [len(b["episode"]) for b in bs] == [8, 8, 8, 8, len(everything) - 32]
    b = bs[1]
    assert b["rgb/static"].shape == (8, 1, 24, 32, 3) and b["rgb/static"].dtype == np.uint8
    assert b["actions"].shape == (8, 4, 8) and b["actions_is_pad"].shape == (8, 4)
    for i, (e, t) in enumerate(zip(b["episode"], b["step"])):
        ep = ds[int(e)]
        np.testing.assert_array_equal(b["rgb/static"][i, 0], ep["rgb/static"][t])
        np.testing.assert_array_equal(b["pointmap/static"][i, 0], ep["pointmap/static"][t])
        for j in range(4):
            past_end = t + j >= len(ep)
            assert b["actions_is_pad"][i, j] == past_end
            np.testing.assert_array_equal(b["actions"][i, j],
                                          ep["actions"][min(t + j, len(ep) - 1)])
        seg = [s for s in ep.language if s.start <= t < s.end]
        assert b["text"][i] == (seg[-1].text if seg else "")


def test_same_seed_same_batches_other_seed_other_order(synthetic):
    first, _ = batches(synthetic)
    again, _ = batches(synthetic, json.dumps(CONFIG))  # JSON text works as well
    assert len(first) == len(again) == 5
    for a, b in zip(first, again):
        same(a, b)
    other, _ = batches(synthetic, dict(CONFIG, seed=4))
    assert pairs(other) != pairs(first) and sorted(pairs(other)) == sorted(pairs(first))


def test_resume_from_state_gives_the_remaining_batches(synthetic):
    config = dict(CONFIG, epochs=2)
    full, states = batches(synthetic, config)
    assert len(full) == 10
    assert states[6] == {"seed": 3, "epoch": 1, "sample_in_epoch": 16}
    for k in (0, 3, 6):
        rest, _ = batches(synthetic, config, state=states[k])
        assert len(rest) == len(full) - k - 1
        for a, b in zip(rest, full[k + 1:]):
            same(a, b)
    with pytest.raises(ValueError, match="seed"):
        pmp.Loader(synthetic, dict(config, seed=5), state=states[0])


def test_ranks_read_disjoint_shards(synthetic):
    whole, _ = batches(synthetic, dict(CONFIG, batch_size=4))
    shards = [pairs(batches(synthetic, dict(CONFIG, batch_size=4, world_size=2, rank=r))[0])
              for r in (0, 1)]
    assert not set(shards[0]) & set(shards[1])
    assert sorted(shards[0] + shards[1]) == sorted(pairs(whole))
    assert abs(len(shards[0]) - len(shards[1])) <= 1


def test_on_the_fly_point_maps_are_unproject(synthetic):
    ds = pmp.Dataset(synthetic)
    config = dict(CONFIG, observations=["pointmap/static"], pointmaps="on_the_fly")
    with pmp.Loader(synthetic, config) as loader:
        assert loader.layout[0]["on_the_fly"]
        b = next(iter(loader))
    for i, (e, t) in enumerate(zip(b["episode"], b["step"])):
        ep = ds[int(e)]
        points, _ = pmp.unproject(ep["depth/static"][t], ep.cameras["static"],
                                  ep["extrinsics/static"][t])
        np.testing.assert_array_equal(b["pointmap/static"][i, 0], points)


def test_normalisation_and_unnormalize(synthetic, tmp_path):
    path = tmp_path / "ds"
    shutil.copytree(synthetic, path)
    run_pmp("preprocess", path, "stats")
    config = dict(CONFIG, normalize={"actions": "mean_std"})
    raw, _ = batches(path)
    with pmp.Loader(path, config) as loader:
        assert set(loader.normalization()) == {"actions"}
        norm = list(loader)
        back = loader.unnormalize("actions", norm[0]["actions"])
    assert not np.allclose(norm[0]["actions"], raw[0]["actions"])
    np.testing.assert_allclose(back, raw[0]["actions"], rtol=1e-5, atol=1e-5)


def test_config_errors_and_collisions(synthetic):
    with pytest.raises(ValueError, match="batch_sise"):
        pmp.Loader(synthetic, dict(CONFIG, batch_sise=3))
    with pytest.raises(ValueError, match="batch_size"):
        pmp.Loader(synthetic, dict(CONFIG, batch_size=0))
    with pytest.raises(pmp.NotFoundError):
        pmp.Loader(synthetic, dict(CONFIG, observations=["rgb/nope"]))
    with pmp.Loader(synthetic, CONFIG, meta_prefix="_") as loader:
        b = next(iter(loader))
        assert "_episode" in b and "_text" in b and "episode" not in b


def test_corrupt_chunk_stops_the_loader_with_corrupt_data_error(synthetic_copy):
    flip_block_byte(synthetic_copy, "rgb/static", episode=1)
    with pmp.Loader(synthetic_copy, dict(CONFIG, shuffle="none")) as loader:
        with pytest.raises(pmp.CorruptDataError, match=r"episode 1 .*stream 'rgb/static'"):
            for _ in loader:
                pass


def test_a_closed_loader_raises_instead_of_crashing(synthetic):
    loader = pmp.Loader(synthetic, CONFIG)
    loader.close()
    for use in (lambda: loader.config, lambda: loader.layout, loader.state,
                lambda: loader.batches_per_epoch, loader.normalization, loader.stats,
                lambda: loader.unnormalize("actions", [0.0])):
        with pytest.raises(ValueError, match="closed"):
            use()
    assert list(loader) == [] and "closed" in repr(loader)


def test_zero_copy_batches_equal_the_copies_and_outlive_the_loader(synthetic):
    copies, _ = batches(synthetic)
    with pmp.Loader(synthetic, CONFIG, copy=False) as loader:
        views = list(loader)  # every batch held: the loader allocates a buffer for each
    assert len(views) == len(copies)
    for v, c in zip(views, copies):
        assert v["rgb/static"].base is not None and c["rgb/static"].base is None
        same(v, c)  # still intact after the loader is gone
    assert not np.shares_memory(views[0]["rgb/static"], views[1]["rgb/static"])
