"""pmp.torch: the loader under torch.utils.data.DataLoader."""

import numpy as np
import pytest

torch = pytest.importorskip("torch")

import pmp  # noqa: E402
import pmp.torch  # noqa: E402
from test_loader import CONFIG, batches, pairs  # noqa: E402

CONFIG2 = dict(CONFIG, epochs=2)


def as_numpy(batch):
    return {k: v.numpy() if isinstance(v, torch.Tensor) else v for k, v in batch.items()}


def test_dataloader_gives_the_loader_batches_one_epoch_per_pass(synthetic):
    want, _ = batches(synthetic, CONFIG2)
    data = pmp.torch.PmpIterableDataset(synthetic, CONFIG2)
    loader = torch.utils.data.DataLoader(data, batch_size=None, num_workers=0)
    epochs = [list(loader) for _ in range(3)]
    assert [len(e) for e in epochs] == [5, 5, 0]  # config epochs=2, then nothing
    got = epochs[0] + epochs[1]
    b = got[0]
    assert isinstance(b["rgb/static"], torch.Tensor) and b["rgb/static"].dtype == torch.uint8
    assert b["actions"].dtype == torch.float32 and isinstance(b["text"], list)
    for g, w in zip(got, want):
        g = as_numpy(g)
        assert g.keys() == w.keys()
        for k in w:
            if isinstance(w[k], np.ndarray):
                np.testing.assert_array_equal(g[k], w[k])
            else:
                assert g[k] == w[k]


def test_state_dict_resumes(synthetic):
    data = pmp.torch.PmpIterableDataset(synthetic, CONFIG2, per_epoch=False)
    it = iter(data)
    seen = [next(it) for _ in range(3)]
    saved = data.state_dict()
    assert saved == {"loader": {"seed": 3, "epoch": 0, "sample_in_epoch": 24}}
    rest = list(it)
    again = pmp.torch.PmpIterableDataset(synthetic, CONFIG2, per_epoch=False)
    again.load_state_dict(saved)
    resumed = list(again)
    assert len(seen) + len(rest) == 10 and len(resumed) == 7
    assert pairs(map(as_numpy, resumed)) == pairs(map(as_numpy, rest))


def test_rank_and_world_from_torch_distributed(synthetic, monkeypatch):
    want = pairs(batches(synthetic, dict(CONFIG, world_size=2, rank=1))[0])
    explicit = pmp.torch.PmpIterableDataset(synthetic, CONFIG, rank=1, world_size=2)
    assert explicit.shard() == (1, 2)
    assert pairs(map(as_numpy, explicit)) == want
    monkeypatch.setattr(torch.distributed, "is_initialized", lambda: True)
    monkeypatch.setattr(torch.distributed, "get_rank", lambda: 1)
    monkeypatch.setattr(torch.distributed, "get_world_size", lambda: 2)
    from_dist = pmp.torch.PmpIterableDataset(synthetic, CONFIG)
    assert from_dist.shard() == (1, 2)
    assert pairs(map(as_numpy, from_dist)) == want


def test_a_training_step(synthetic):
    data = pmp.torch.PmpIterableDataset(synthetic, dict(CONFIG, observations=["state"], epochs=3))
    model = torch.nn.Linear(8, 4 * 8)
    opt = torch.optim.SGD(model.parameters(), lr=0.1)
    losses = []
    for _ in range(3):
        for batch in torch.utils.data.DataLoader(data, batch_size=None):
            pred = model(batch["state"][:, 0]).view(-1, 4, 8)
            loss = ((pred - batch["actions"]) ** 2).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
            losses.append(loss.item())
    assert len(losses) == 15 and np.mean(losses[-5:]) < np.mean(losses[:5])
