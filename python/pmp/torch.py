"""pmp.torch: the pmp streaming loader as a torch.utils.data.IterableDataset.

    import torch, pmp.torch
    data = pmp.torch.PmpIterableDataset("ds", {"batch_size": 64, "workers": 2, "seed": 0})
    loader = torch.utils.data.DataLoader(data, batch_size=None, num_workers=0,
                                         pin_memory=True)
    for epoch in range(10):
        for batch in loader:              # one epoch per pass (per_epoch=True)
            batch["actions"]              # torch.float32 (64, 10, A)
            ...
        torch.save({"data": data.state_dict(), ...}, "ckpt.pt")

The pmp loader assembles whole batches on its own worker threads (config["workers"]), so the
DataLoader gets batch_size=None (batches are already collated) and num_workers=0 (more worker
processes would each read the whole shard). Under torch.distributed, the rank and world size
come from the process group, so every rank reads its own shard; at a batch boundary every
rank has the same state_dict().
"""

from __future__ import annotations

from typing import Any, Dict, Iterator, Mapping, Optional, Union

import numpy as np
import torch
import torch.distributed
from torch.utils.data import IterableDataset, get_worker_info

from ._loader import Loader

__all__ = ["PmpIterableDataset", "to_torch"]


def to_torch(batch: Mapping[str, Any]) -> Dict[str, Any]:
    """A pmp batch with every NumPy array as a torch tensor sharing its memory
    (torch.from_numpy); lists of str stay lists."""
    return {k: torch.from_numpy(v) if isinstance(v, np.ndarray) else v for k, v in batch.items()}


class PmpIterableDataset(IterableDataset):
    """Batches of a pmp dataset as dicts of torch tensors (see pmp.Loader for the keys,
    dtypes and shapes).

    PmpIterableDataset(dataset, config=None, state=None, *, rank=None, world_size=None,
                       per_epoch=True, meta_prefix="", copy=True)

      dataset    the dataset directory
      config     the trainer's loader configuration (dict or JSON text, as for pmp.Loader)
      state      a state_dict()["loader"] (or pmp.Loader.state()) to resume from
      rank, world_size  the shard to read; None: from torch.distributed when it is
                 initialised, else from config (default rank 0 of 1)
      per_epoch  True: each iteration yields the batches from the current position to the end
                 of that epoch (so `for epoch ...: for batch in loader` works, and ends once
                 config["epochs"] epochs are done, if set); False: one iteration runs the loader
                 as configured (config["epochs"], 0 = endless)
      copy       False: tensors share the loader's batch buffers (no copy; see pmp.Loader)

    Iterating again continues after the last batch delivered. state_dict() /
    load_state_dict() save and restore that position (a resumed run gets the batches the
    interrupted one would have got next).
    """

    def __init__(self, dataset: Any, config: Union[Mapping[str, Any], str, None] = None,
                 state: Optional[Mapping[str, Any]] = None, *, rank: Optional[int] = None,
                 world_size: Optional[int] = None, per_epoch: bool = True,
                 meta_prefix: str = "", copy: bool = True):
        super().__init__()
        if isinstance(config, str):
            import json
            config = json.loads(config)
        self.dataset = dataset
        self.config = dict(config or {})
        self.per_epoch = per_epoch
        self.meta_prefix = meta_prefix
        self.copy = copy
        self._rank, self._world = rank, world_size
        self._state = dict(state) if state is not None else None

    def shard(self) -> tuple:
        """(rank, world_size) this dataset reads: the arguments, else torch.distributed's when
        initialised, else the config's."""
        if self._rank is not None or self._world is not None:
            return (self._rank or 0, self._world or 1)
        if torch.distributed.is_available() and torch.distributed.is_initialized():
            return (torch.distributed.get_rank(), torch.distributed.get_world_size())
        return (int(self.config.get("rank", 0)), int(self.config.get("world_size", 1)))

    def _loader(self) -> Loader:
        config = dict(self.config)
        config["rank"], config["world_size"] = self.shard()
        return Loader(self.dataset, config, state=self._state, meta_prefix=self.meta_prefix,
                      copy=self.copy)

    def __iter__(self) -> Iterator[Dict[str, Any]]:
        info = get_worker_info()
        if info is not None and info.num_workers > 1:
            raise RuntimeError(
                "PmpIterableDataset: use DataLoader(num_workers=0): the pmp loader has its own "
                "worker threads (config['workers']), and each of several worker processes "
                "would read the whole shard")
        with self._loader() as loader:
            start = loader.state()["epoch"]
            for batch in loader:
                self._state = loader.state()
                yield to_torch(batch)
                if self.per_epoch and self._state["epoch"] != start:
                    return  # that batch ended the epoch

    def state_dict(self) -> Dict[str, Any]:
        """{"loader": position after the last batch delivered} (None before the first)."""
        return {"loader": dict(self._state) if self._state is not None else None}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Resumes from a state_dict(): the next iteration starts after that batch."""
        s = state.get("loader")
        self._state = dict(s) if s is not None else None
