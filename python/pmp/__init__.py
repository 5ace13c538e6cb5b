"""pmp: the pmp dataset format, preprocessing and streaming training reader from Python.

The C++ libraries of pmp (formats, preprocess, datasets) bound with pybind11; NumPy in, NumPy
out. No LibTorch is needed; `pmp.torch` adapts the loader to torch.utils.data.

    import pmp
    ds = pmp.Dataset("ds")                         # a committed version, read-only
    rgb = ds[0]["rgb/static"][10]                  # uint8 (H, W, 3): episode 0, step 10
    depth = ds.read("episode_key", "depth/static", 0, 20)   # float32 (20, H, W), metres

    with pmp.DatasetWriter("new_ds") as w:         # write from NumPy, committed atomically
        w.declare_stream("actions", "float32", (7,))
        w.write_episode("ep0", {"actions": actions})          # (T, 7)

    points, valid = pmp.unproject(depth[0], ds[0].cameras["static"], pose)
    idx = pmp.fps(points[valid == 1], 1024)

    for batch in pmp.Loader("ds", {"batch_size": 32, "epochs": 1, ...}):
        batch["actions"]                           # float32 (32, 10, A)

Errors are pmp.Error subclasses carrying the C++ message: NotFoundError (also KeyError),
DatasetNotFoundError (also FileNotFoundError), CorruptDataError and FormatError,
InvalidArgumentError (also ValueError), AlreadyExistsError, BusyError, IoError (also OSError).
See python/README.md.
"""

from . import _pmp
from ._pmp import (
    FORMAT_VERSION,
    AlreadyExistsError,
    BusyError,
    CorruptDataError,
    DatasetNotFoundError,
    Error,
    FormatError,
    Intrinsics,
    InvalidArgumentError,
    IoError,
    LanguageSegment,
    NotFoundError,
    StreamInfo,
    fill_depth,
    fps,
    knn,
    rescale_intrinsics,
    resize_nearest,
    unproject,
)
from ._dataset import Dataset, Episode, Episodes, StreamView
from ._loader import Loader
from ._policy import Policy
from ._writer import DatasetWriter, EpisodeWriter

__version__ = _pmp.__version__

__all__ = [
    "FORMAT_VERSION",
    "AlreadyExistsError",
    "BusyError",
    "CorruptDataError",
    "Dataset",
    "DatasetNotFoundError",
    "DatasetWriter",
    "Episode",
    "EpisodeWriter",
    "Episodes",
    "Error",
    "FormatError",
    "Intrinsics",
    "InvalidArgumentError",
    "IoError",
    "LanguageSegment",
    "Loader",
    "NotFoundError",
    "Policy",
    "StreamInfo",
    "StreamView",
    "fill_depth",
    "fps",
    "knn",
    "rescale_intrinsics",
    "resize_nearest",
    "unproject",
]
