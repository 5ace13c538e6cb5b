"""Streaming: pmp.Loader, the C++ training reader as a Python iterator of batch dicts."""

from __future__ import annotations

from typing import Any

from . import _pmp


class Loader(_pmp.Loader):
    """The streaming training reader (datasets::Loader) as an iterator of batches.

    Loader(dataset, config=None, state=None, meta_prefix="", copy=True)

      dataset  the dataset directory
      config   the trainer's "loader" configuration as a dict or JSON text
               (datasets::LoaderConfig::from_json; absent fields keep their defaults; unknown
               ones are errors). Sharding: "world_size" and "rank".
      state    a dict from state() to resume right after the batch it was taken at
      copy     False: arrays are views of the loader's batch buffer instead of copies (one
               memcpy per key saved); the buffer is reused once every array of it is gone

    for batch in loader: batch is a dict of NumPy arrays, e.g.
      batch["rgb/static"]         uint8 (B, history, H, W, 3)
      batch["pointmap/static"]    float32 (B, history, H, W, 3), metres (or normalised)
      batch["actions"]            float32 (B, action_chunk, A)
      batch["actions_is_pad"]     uint8 (B, action_chunk)
      batch["episode"], ["step"]  int64 (B,); batch["text"], ["task"]: lists of B str
    It ends after config["epochs"] epochs (never with epochs 0, the default).

    Also: state(), config, layout, samples_per_epoch, batches_per_epoch, total_samples,
    normalization(), unnormalize(key, values), stats(), close(). As a context manager it
    close()s (joins the worker threads) on exit.
    """

    def __enter__(self) -> "Loader":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def __repr__(self) -> str:
        try:
            c = self.config
        except ValueError:
            return "<pmp.Loader (closed)>"
        return (f"<pmp.Loader batch {c['batch_size']}, {self.batches_per_epoch} batches per "
                f"epoch, rank {c['rank']} of {c['world_size']}>")
