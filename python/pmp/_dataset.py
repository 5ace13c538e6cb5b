"""Reading: pmp.Dataset with its episode and stream views.

The C++ half (pmp._pmp.Dataset) opens a committed version and reads step ranges into new
NumPy arrays; this module adds the Python conveniences on top of it:

    ds = pmp.Dataset("data/calvin")
    ep = ds[0]                          # or ds["episode_key"], ds.episodes[-1]
    depth = ep["depth/static"][10:20]   # float32 (10, H, W), metres
    frame = ep.frame(10)                # {stream: array of one step}
"""

from __future__ import annotations

import operator
from collections.abc import Sequence
from typing import Any, Dict, Iterator, List, Optional, Union

import numpy as np

from . import _pmp

EpisodeRef = Union[int, str]


class Dataset(_pmp.Dataset):
    """A committed version of a pmp dataset, opened read-only.

    Dataset(path, version=None, cache_bytes=64 MiB)

      path         the dataset directory (str or os.PathLike)
      version      the committed version to open (see .versions); None: the latest
      cache_bytes  bytes of decoded blocks kept for reads covering part of a block; 0: none

    Episodes:    len(ds); ds[i] or ds["key"] -> Episode; ds.episodes (a sequence of them);
                 iterating yields every Episode in dataset order.
    Streams:     ds.streams -> {name: StreamInfo(dtype, shape per step, codec, ...)}.
    Reading:     ds.read(episode, stream, start=0, stop=None) -> np.ndarray
                 (stop - start, *shape), or ds[episode][stream][start:stop].
    Checking:    ds.verify() -> list of problems (empty: every block intact).
    Describing:  ds.inspect() (the dict of `pmp inspect --json`), ds.identity(),
                 ds.versions, ds.version, ds.attrs, ds.cameras.

    Reads release the GIL while blocks are read, checksummed and decoded, so threads read in
    parallel. Errors: pmp.DatasetNotFoundError (also FileNotFoundError) for a missing dataset,
    pmp.NotFoundError (also KeyError) for a missing episode or stream,
    pmp.CorruptDataError naming the episode, stream and chunk for damaged bytes, ValueError
    for a step range outside the episode. Use as a context manager to close() on exit.
    """

    def __len__(self) -> int:
        return self.num_episodes

    def __getitem__(self, episode: EpisodeRef) -> "Episode":
        """The episode with this index (negative counts from the end) or key."""
        if isinstance(episode, slice):
            return self.episodes[episode]
        return Episode(self, self.episode_index(episode))

    def __iter__(self) -> Iterator["Episode"]:
        for i in range(self.num_episodes):
            yield Episode(self, i)

    def __contains__(self, key: object) -> bool:
        """True for the key (str) of an episode of this version."""
        if not isinstance(key, str):
            return False
        try:
            self.episode_index(key)
        except _pmp.NotFoundError:
            return False
        return True

    @property
    def episodes(self) -> "Episodes":
        """The episodes in dataset order, as a sequence (indexable by int, key or slice)."""
        return Episodes(self)

    def episode(self, episode: EpisodeRef) -> "Episode":
        """The episode with this index or key (same as ds[episode])."""
        return Episode(self, self.episode_index(episode))

    def summary(self, **options: Any) -> Dict[str, Any]:
        """Same as inspect(): the dict `pmp inspect --json` prints."""
        return self.inspect(**options)

    def __enter__(self) -> "Dataset":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def __repr__(self) -> str:
        if self.closed:
            return "<pmp.Dataset (closed)>"
        return (f"<pmp.Dataset {str(self.path)!r} version {self.version}: "
                f"{self.num_episodes} episodes, {self.total_steps} steps, "
                f"{len(self.streams)} streams>")


class Episodes(Sequence):
    """The episodes of a Dataset: ds.episodes[i] (negative counts from the end),
    ds.episodes["key"], ds.episodes[2:5] (a list), len(), iteration, `"key" in episodes`.
    An index out of range raises IndexError; a missing key pmp.NotFoundError (a KeyError)."""

    def __init__(self, dataset: Dataset):
        self._ds = dataset

    def __len__(self) -> int:
        return self._ds.num_episodes

    def __getitem__(self, item):  # type: ignore[override]
        if isinstance(item, slice):
            return [Episode(self._ds, i) for i in range(*item.indices(len(self)))]
        if isinstance(item, str):
            return Episode(self._ds, self._ds.episode_index(item))
        i = operator.index(item)
        n = len(self)
        if not -n <= i < n:
            raise IndexError(f"episode {i} out of range ({n} episodes)")
        return Episode(self._ds, i % n)

    def __contains__(self, item: object) -> bool:
        if isinstance(item, Episode):
            return item.dataset is self._ds
        return item in self._ds

    def keys(self) -> List[str]:
        """Every episode key, in dataset order."""
        return [self._ds._episode_key(i) for i in range(len(self))]

    def __repr__(self) -> str:
        return f"<pmp.Episodes of {len(self)}>"


class Episode:
    """One episode of a Dataset (a light view: nothing is read until asked).

    Attributes:
      index      position in the dataset, 0-based
      key        the writer's unique id (e.g. the source file)
      num_steps  steps (also .length and len(episode))
      metadata   dict (source, robot, success, ... as the writer stored them)
      cameras    {camera: pmp.Intrinsics} recorded for this episode (also .intrinsics)
      language   [pmp.LanguageSegment] (start, end steps; text; task; embedding)
      streams    names of the streams this episode holds

    episode[stream] -> StreamView (slice it: episode["actions"][10:20]);
    episode.read(stream, start=0, stop=None) -> np.ndarray (stop - start, *shape);
    episode.frame(t, streams=None) -> {stream: array of one step}.
    """

    __slots__ = ("_ds", "_index")

    def __init__(self, dataset: Dataset, index: int):
        self._ds = dataset
        self._index = int(index)

    @property
    def dataset(self) -> Dataset:
        """The Dataset this episode belongs to."""
        return self._ds

    @property
    def index(self) -> int:
        """Position in the dataset, 0-based."""
        return self._index

    @property
    def key(self) -> str:
        """The writer's unique, stable id of the episode (e.g. the source file)."""
        return self._ds._episode_key(self._index)

    @property
    def num_steps(self) -> int:
        """Steps in the episode (every stream of it holds this many)."""
        return self._ds._episode_num_steps(self._index)

    length = num_steps

    def __len__(self) -> int:
        return self.num_steps

    @property
    def metadata(self) -> Dict[str, Any]:
        """The episode's metadata as a new dict (source, robot, success, ...)."""
        return self._ds._episode_metadata(self._index)

    @property
    def cameras(self) -> Dict[str, "_pmp.Intrinsics"]:
        """{camera name: pmp.Intrinsics (pixels)} recorded for this episode."""
        return self._ds._episode_cameras(self._index)

    intrinsics = cameras

    @property
    def language(self) -> List["_pmp.LanguageSegment"]:
        """Language annotations: pmp.LanguageSegment over steps [start, end)."""
        return self._ds._episode_language(self._index)

    @property
    def streams(self) -> List[str]:
        """Names of the streams this episode holds, in name order."""
        return self._ds._episode_streams(self._index)

    def __contains__(self, stream: object) -> bool:
        return isinstance(stream, str) and stream in self.streams

    def __getitem__(self, stream: str) -> "StreamView":
        """A view of one stream; pmp.NotFoundError (a KeyError) if the episode lacks it."""
        if stream not in self.streams:
            # The C++ message names the dataset, episode and stream.
            self._ds.read(self._index, stream, 0, 0)
        return StreamView(self, stream)

    def read(self, stream: str, start: int = 0, stop: Optional[int] = None) -> np.ndarray:
        """Steps [start, stop) of `stream` as a new array (stop - start, *shape); negative
        bounds count from the end. Same as Dataset.read(episode, stream, start, stop)."""
        return self._ds.read(self._index, stream, start, stop)

    def frame(self, step: int, streams: Optional[Sequence] = None) -> Dict[str, np.ndarray]:
        """One step of several streams (default: all of this episode's): {stream: array of
        the stream's per-step shape}. A negative step counts from the end."""
        n = self.num_steps
        if not -n <= step < n:
            raise IndexError(f"step {step} outside the episode's {n} steps")
        step %= n
        names = self.streams if streams is None else list(streams)
        return {s: self._ds.read(self._index, s, step, step + 1)[0] for s in names}

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Episode) and other._ds is self._ds and other._index == self._index

    def __hash__(self) -> int:
        return hash((id(self._ds), self._index))

    def __repr__(self) -> str:
        return f"<pmp.Episode {self._index} {self.key!r}: {self.num_steps} steps>"


class StreamView:
    """One stream of one episode, read on indexing (nothing is read before).

      view[t]           one step, shape = the stream's per-step shape
      view[a:b]         steps [a, b) (a slice with any step, negative bounds as in Python)
      view[a:b, ...]    the remaining indices apply to the per-step axes: view[:, 0] etc.
      view[[1, 5, 9]]   the listed steps
      np.asarray(view)  every step, (num_steps, *shape)

    Attributes: name, dtype (numpy.dtype), shape ((num_steps, *per-step shape)),
    step_shape, info (StreamInfo), len(view) = num_steps.
    """

    __slots__ = ("_ep", "_name", "_info", "_steps")

    def __init__(self, episode: Episode, name: str):
        self._ep = episode
        self._name = name
        self._info = episode.dataset.stream(name)
        self._steps = episode.num_steps

    @property
    def name(self) -> str:
        """The stream's name."""
        return self._name

    @property
    def info(self) -> "_pmp.StreamInfo":
        """The stream's declaration (dtype, per-step shape, codec, filter, attrs)."""
        return self._info

    @property
    def dtype(self) -> np.dtype:
        """numpy.dtype of the arrays a read returns."""
        return self._info.dtype

    @property
    def step_shape(self) -> tuple:
        """Shape of one step."""
        return self._info.shape

    @property
    def shape(self) -> tuple:
        """(num_steps, *step_shape): the shape of np.asarray(view)."""
        return (self._steps,) + tuple(self._info.shape)

    @property
    def ndim(self) -> int:
        """1 + len(step_shape)."""
        return 1 + len(self._info.shape)

    def __len__(self) -> int:
        return self._steps

    def read(self, start: int = 0, stop: Optional[int] = None) -> np.ndarray:
        """Steps [start, stop) as a new array; negative bounds count from the end."""
        return self._ep.read(self._name, start, stop)

    def _steps_at(self, item) -> np.ndarray:
        n = self._steps
        if isinstance(item, slice):
            start, stop, step = item.indices(n)
            if step == 1:
                return self.read(start, max(start, stop))
            idx = range(start, stop, step)
            if len(idx) == 0:
                return np.empty((0,) + tuple(self._info.shape), self._info.dtype)
            lo, hi = min(idx), max(idx) + 1
            block = self.read(lo, hi)
            return block[np.asarray(idx) - lo]
        if isinstance(item, (list, np.ndarray)):
            idx = np.asarray(item)
            if idx.dtype == bool:
                if idx.shape != (n,):
                    raise IndexError(f"boolean index of shape {idx.shape} for {n} steps")
                idx = np.flatnonzero(idx)
            if idx.size and idx.dtype.kind not in "iu":
                raise IndexError("step indices must be integers")
            idx = idx.astype(np.int64).reshape(-1)
            if idx.size and (idx.min() < -n or idx.max() >= n):
                raise IndexError(f"step index out of range ({n} steps)")
            idx %= max(n, 1)
            out = np.empty((idx.size,) + tuple(self._info.shape), self._info.dtype)
            for j, t in enumerate(idx):
                out[j] = self.read(int(t), int(t) + 1)[0]
            return out
        t = operator.index(item)
        if not -n <= t < n:
            raise IndexError(f"step {t} outside the episode's {n} steps")
        t %= n
        return self.read(t, t + 1)[0]

    def __getitem__(self, item) -> np.ndarray:
        if isinstance(item, tuple):
            if not item:
                return self.read()
            first, rest = item[0], item[1:]
            if first is Ellipsis:
                return self.read()[item]
            steps = self._steps_at(first)
            if isinstance(first, (slice, list, np.ndarray)):
                return steps[(slice(None),) + rest]
            return steps[rest]
        if item is Ellipsis:
            return self.read()
        return self._steps_at(item)

    def __array__(self, dtype=None) -> np.ndarray:
        a = self.read()
        return a if dtype is None else a.astype(dtype)

    def __repr__(self) -> str:
        return (f"<pmp.StreamView {self._name!r} of episode {self._ep.index}: "
                f"{self._info.dtype} {self.shape}, codec {self._info.codec}>")
