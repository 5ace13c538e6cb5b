"""Writing: pmp.DatasetWriter and its episode writers.

    with pmp.DatasetWriter("out/ds") as w:
        w.declare_stream("actions", np.float32, (7,))
        w.declare_stream("rgb/front", np.uint8, (64, 64, 3), codec="png")
        with w.episode("demo_0000", metadata={"success": True}) as ep:
            for t in range(T):
                ep.append({"actions": a[t], "rgb/front": rgb[t]})   # one step each
        # or whole arrays: ep.append({"actions": a, "rgb/front": rgb})  (T, ...) each
    # leaving an episode's block finishes it (committed by default at once); an exception
    # inside it abandons the episode, so nothing half-written is ever committed.
"""

from __future__ import annotations

from typing import Any, Dict, Iterable, Mapping, Optional, Sequence, Union

import numpy as np

from . import _pmp


def _as_steps(info: "_pmp.StreamInfo", value: Any, where: str) -> np.ndarray:
    """`value` as a C-contiguous array of whole steps (T, *info.shape) in the stream's dtype.

    One step (shape == info.shape) gets a leading axis of 1. Casts: any integer or bool array
    into an integer stream when every value fits; integers, bools and floats into a float
    stream (float64 -> float32 rounds). Anything else is a ValueError."""
    a = np.asarray(value)
    shape = tuple(info.shape)
    if a.ndim == len(shape) and a.shape == shape:
        a = a[np.newaxis]
    elif a.ndim != len(shape) + 1 or a.shape[1:] != shape:
        raise ValueError(f"{where}: array of shape {a.shape}, expected {shape} (one step) or "
                         f"(steps, {', '.join(map(str, shape))}{',' if len(shape) == 1 else ''})")
    target = info.dtype
    if a.dtype != target:
        kind = a.dtype.kind
        if target.kind in "iu" and kind in "biu":
            if a.size and kind != "b":
                lim = np.iinfo(target)
                lo, hi = a.min(), a.max()
                if lo < lim.min or hi > lim.max:
                    raise ValueError(f"{where}: values in [{lo}, {hi}] do not fit {target}")
        elif not (target.kind == "f" and kind in "biuf"):
            raise ValueError(f"{where}: cannot store {a.dtype} values in a {target} stream")
        a = a.astype(target)
    return np.ascontiguousarray(a)


def _segment(s: Any) -> "_pmp.LanguageSegment":
    if isinstance(s, _pmp.LanguageSegment):
        return s
    if isinstance(s, Mapping):
        return _pmp.LanguageSegment(**s)
    return _pmp.LanguageSegment(*s)


def _intrinsics(k: Any) -> "_pmp.Intrinsics":
    if isinstance(k, _pmp.Intrinsics):
        return k
    if isinstance(k, Mapping):
        return _pmp.Intrinsics(**k)
    raise TypeError(f"intrinsics must be pmp.Intrinsics or a dict of its fields, not {type(k)}")


class EpisodeWriter:
    """Writes one episode's streams; made by DatasetWriter.episode() (a new episode) or
    DatasetWriter.extend_episode() (new streams of an existing one).

      append({stream: array, ...}) or append(stream, array): each array is one step (the
          stream's per-step shape) or several (steps, *shape); steps are appended in order.
      set_metadata(dict), set_camera(name, pmp.Intrinsics), set_language([segments])
      finish(): hands the episode to the writer (committed per its commit_every_* options;
          by default at once). abandon(): drops it.

    As a context manager it finishes on a normal exit and abandons on an exception. Every
    stream the episode was begun with must end with the same number of steps.
    """

    def __init__(self, native: "_pmp.EpisodeWriter"):
        self._w = native
        self._infos = native.streams

    @property
    def key(self) -> str:
        """The episode's key."""
        return self._w.key

    @property
    def extends(self) -> Optional[int]:
        """The index of the episode this adds streams to; None for a new episode."""
        return self._w.extends

    @property
    def streams(self) -> Dict[str, "_pmp.StreamInfo"]:
        """The streams this episode writes: {name: StreamInfo}."""
        return dict(self._infos)

    @property
    def steps(self) -> Dict[str, int]:
        """Steps appended so far, per stream."""
        return self._w.steps

    @property
    def finished(self) -> bool:
        """True after finish()."""
        return self._w.finished

    def append(self, data: Union[Mapping[str, Any], str], array: Any = None) -> None:
        """Appends steps: append({stream: array, ...}) or append(stream, array).

        Each array is one step (shape = the stream's per-step shape) or (steps, *shape),
        converted to the stream's dtype when that loses nothing but float rounding (see the
        module). All arrays of one call are checked before any is appended. The GIL is
        released while a full chunk is compressed."""
        if isinstance(data, str):
            data = {data: array}
        elif array is not None:
            raise TypeError("append(stream, array) or append({stream: array})")
        prepared = []
        for name, value in data.items():
            info = self._infos.get(name)
            if info is None:
                raise _pmp.InvalidArgumentError(
                    f"episode '{self.key}': stream '{name}' is not one of the streams it was "
                    f"begun with ({', '.join(self._infos) or 'none'})")
            prepared.append((name, _as_steps(info, value, f"episode '{self.key}', stream "
                                                         f"'{name}'")))
        for name, a in prepared:
            self._w._append(name, a)

    def set_metadata(self, metadata: Mapping[str, Any]) -> None:
        """Replaces the episode's metadata (a dict of JSON values; NumPy scalars allowed)."""
        self._w.set_metadata(metadata)

    def set_camera(self, name: str, intrinsics: Any) -> None:
        """Records camera `name`'s intrinsics (pmp.Intrinsics or a dict of its fields)."""
        self._w.set_camera(name, _intrinsics(intrinsics))

    def set_language(self, segments: Iterable[Any]) -> None:
        """Sets the language annotations: pmp.LanguageSegment objects, dicts of their fields
        or (start, end, text[, task]) tuples; steps [start, end), end exclusive."""
        self._w.set_language([_segment(s) for s in segments])

    def finish(self) -> None:
        """Hands the episode to the writer. ValueError if its streams hold different step
        counts or a language segment leaves the episode."""
        self._w.finish()

    def abandon(self) -> None:
        """Drops the episode: nothing of it is committed and its key can be begun again."""
        self._w.abandon()

    def __enter__(self) -> "EpisodeWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            if not self._w.finished:
                self.finish()
        else:
            self.abandon()

    def __repr__(self) -> str:
        state = "finished" if self.finished else "open"
        return f"<pmp.EpisodeWriter {self.key!r} ({state}): {self.steps}>"


class DatasetWriter(_pmp.DatasetWriter):
    """The one writer of a dataset directory: creates the dataset, or opens it to add
    episodes (and streams of existing episodes).

    DatasetWriter(path, chunk_bytes=8 MiB, data_file_bytes=1 GiB, commit_every_episodes=1,
                  commit_every_seconds=0, keep_versions=16, writer="pmp python")

      declare_stream(name, dtype, shape=(), codec="zstd", level=3, filter="none", attrs=None)
      declare_streams({name: example (T, ...) array}, codecs=None): declares them all from
          arrays, with conventional codecs (png for rgb/<cam>, shuffle for floats)
      episode(key, metadata=None, streams=None, cameras=None, language=None) -> EpisodeWriter
          a new episode over `streams` (default: every declared stream)
      write_episode(key, {stream: (T, ...) array}, metadata=None, ...) one call, one episode
      extend_episode(episode, streams) -> EpisodeWriter: new streams of an existing episode
      has_episode(key): True if committed or finished (a resumed job skips it)
      set_attrs(dict), commit(), close()

    Commits are atomic (a crash leaves the last commit readable). As a context manager it
    close()s on exit, committing every finished episode, also when an exception leaves the
    block (episodes still open are abandoned). pmp.BusyError if another writer holds LOCK.
    """

    def episode(self, key: str, metadata: Optional[Mapping[str, Any]] = None, *,
                streams: Optional[Sequence[str]] = None,
                cameras: Optional[Mapping[str, Any]] = None,
                language: Optional[Iterable[Any]] = None) -> EpisodeWriter:
        """Begins a new episode. `streams` (default: every declared stream) must all receive
        the same number of steps; `cameras` maps a camera name to its pmp.Intrinsics (or a
        dict of fields); `language` as for EpisodeWriter.set_language. pmp.AlreadyExistsError
        if the key is committed, finished or open in another episode writer."""
        w = EpisodeWriter(self._begin_episode(key, None if streams is None else list(streams),
                                              metadata))
        try:
            for name, k in (cameras or {}).items():
                w.set_camera(name, k)
            if language is not None:
                w.set_language(language)
        except BaseException:
            w.abandon()
            raise
        return w

    begin_episode = episode

    def declare_streams(self, arrays: Mapping[str, Any], *,
                        codecs: Optional[Mapping[str, Any]] = None,
                        one_step: bool = False) -> Dict[str, "_pmp.StreamInfo"]:
        """Declares a stream for every array of `arrays` ({name: (T, *shape) array}, or one
        step each with one_step=True), taking dtype and per-step shape from it, with the
        codec SPEC.md's conventions suggest: "png" for rgb/<cam> uint8 (H, W, 3), zstd with
        the shuffle filter for float streams, zstd with delta for int64 "timestamp", zstd
        otherwise. `codecs` overrides per stream: {name: "lz4"} or {name: {"codec": ...,
        "level": ..., "filter": ..., "attrs": {...}}}. Streams already declared are checked
        to match. Returns {name: StreamInfo}."""
        out = {}
        for name, value in arrays.items():
            a = np.asarray(value)
            shape = a.shape if one_step else a.shape[1:]
            spec = {"codec": "zstd", "level": 3, "filter": "none", "attrs": None}
            if name.startswith("rgb/") and a.dtype == np.uint8 and len(shape) == 3 and (
                    shape[2] == 3):
                spec["codec"] = "png"
            elif a.dtype.kind == "f":
                spec["filter"] = "shuffle"
            elif name == "timestamp" and a.dtype == np.int64:
                spec["filter"] = "delta"
            given = (codecs or {}).get(name)
            if isinstance(given, str):
                spec["codec"] = given
                if given in ("png", "jpeg"):
                    spec["filter"] = "none"
            elif given is not None:
                spec.update(given)
            out[name] = self.declare_stream(name, a.dtype, shape, codec=spec["codec"],
                                            level=spec["level"], filter=spec["filter"],
                                            attrs=spec["attrs"])
        return out

    def write_episode(self, key: str, data: Mapping[str, Any],
                      metadata: Optional[Mapping[str, Any]] = None, *,
                      cameras: Optional[Mapping[str, Any]] = None,
                      language: Optional[Iterable[Any]] = None) -> None:
        """Writes a whole episode at once: `data` maps each stream to its (T, *shape) array
        (the episode holds exactly these streams)."""
        with self.episode(key, metadata, streams=list(data), cameras=cameras,
                          language=language) as ep:
            ep.append(data)

    def extend_episode(self, episode: Union[int, str], streams: Sequence[str]) -> EpisodeWriter:
        """Adds new declared streams to an existing episode (by index or key): each must get
        exactly the episode's number of steps. Cameras may be added; metadata and language
        stay as they are."""
        return EpisodeWriter(self._extend_episode(episode, list(streams)))

    def __enter__(self) -> "DatasetWriter":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def __repr__(self) -> str:
        if self.closed:
            return f"<pmp.DatasetWriter {str(self.path)!r} (closed)>"
        return (f"<pmp.DatasetWriter {str(self.path)!r}: {self.num_episodes} episodes, "
                f"{len(self.streams)} streams>")
