#!/usr/bin/env python3
"""Converts a directory of NumPy episodes into a pmp dataset.

    PYTHONPATH=build/python /usr/bin/python3 python/examples/npz_to_pmp.py EPISODES_DIR OUT
        [--commit-every 10] [--codec rgb/front=jpeg ...]

Two layouts, mixed freely:
- EPISODES_DIR/<key>.npz: one file per episode (its key is the file name without .npz). Every
  array in it is one stream of shape (T, ...), named by its key in the archive: "actions",
  "rgb/front" (np.savez(path, **{"rgb/front": frames}) stores the slash), "depth/front", ...
  An optional string array "metadata" holds the episode's metadata as JSON text.
- EPISODES_DIR/<key>/: one file per step, read in name order (000000.npz, 000001.npz, ...),
  each holding that step's arrays without the leading T axis, and a JSON sidecar
  <key>/episode.json: {"metadata": {...}, "cameras": {name: {"fx", "fy", "cx", "cy",
  "width", "height"}}, "language": [{"start", "end", "text", "task"}]} (every part optional).
All arrays of an episode must hold the same T. Streams are declared from the first episode
with DatasetWriter.declare_streams (PNG for rgb/<cam>, zstd + shuffle for floats); --codec
overrides one stream's codec.

Re-running resumes: episodes whose key the dataset holds are skipped, so an interrupted
conversion loses at most the episodes since its last commit.
"""

import argparse
import json
import sys
from pathlib import Path

import numpy as np

import pmp


def read_episode_file(path: Path):
    """One <key>.npz: (arrays (T, ...) by stream, metadata, cameras, language)."""
    with np.load(path, allow_pickle=False) as npz:
        arrays = {name: npz[name] for name in npz.files if name != "metadata"}
        metadata = json.loads(str(npz["metadata"])) if "metadata" in npz.files else {}
    return arrays, metadata, {}, []


def read_step_files(directory: Path):
    """One <key>/ of per-step .npz files and episode.json: the steps stacked into (T, ...)."""
    steps = sorted(directory.glob("*.npz"))
    if not steps:
        raise ValueError("no step files (*.npz)")
    columns = {}
    for i, path in enumerate(steps):
        with np.load(path, allow_pickle=False) as npz:
            if i > 0 and set(npz.files) != set(columns):
                raise ValueError(f"{path.name} holds {sorted(npz.files)}, the first step "
                                 f"{sorted(columns)}")
            for name in npz.files:
                columns.setdefault(name, []).append(npz[name])
    arrays = {name: np.stack(values) for name, values in columns.items()}
    sidecar = directory / "episode.json"
    side = json.loads(sidecar.read_text()) if sidecar.exists() else {}
    return (arrays, dict(side.get("metadata", {})), dict(side.get("cameras", {})),
            list(side.get("language", [])))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("episodes", type=Path,
                   help="directory of <key>.npz files and/or <key>/ step directories")
    p.add_argument("out", type=Path, help="dataset directory to create or extend")
    p.add_argument("--commit-every", type=int, default=10,
                   help="commit after this many episodes (default 10)")
    p.add_argument("--codec", action="append", default=[], metavar="STREAM=CODEC",
                   help="codec of one stream, e.g. rgb/front=jpeg (repeatable)")
    args = p.parse_args(argv)

    codecs = dict(c.split("=", 1) for c in args.codec)
    sources = sorted([f for f in args.episodes.glob("*.npz")] +
                     [d for d in args.episodes.iterdir() if d.is_dir()],
                     key=lambda f: f.name)
    if not sources:
        print(f"npz_to_pmp: no .npz files or episode directories in {args.episodes}",
              file=sys.stderr)
        return 1
    written = skipped = 0
    with pmp.DatasetWriter(args.out, commit_every_episodes=args.commit_every,
                           writer="npz_to_pmp.py") as w:
        for source in sources:
            key = source.stem if source.is_file() else source.name
            if w.has_episode(key):
                skipped += 1
                continue
            try:
                arrays, metadata, cameras, language = (
                    read_episode_file(source) if source.is_file() else read_step_files(source))
            except (OSError, ValueError, KeyError) as e:
                print(f"npz_to_pmp: {source}: {e}", file=sys.stderr)
                return 1
            metadata.setdefault("source", source.name)
            w.declare_streams(arrays, codecs=codecs)  # checks later episodes match the first
            w.write_episode(key, arrays, metadata=metadata, cameras=cameras, language=language)
            written += 1
    ds = pmp.Dataset(args.out)
    print(f"{args.out}: {len(ds)} episodes ({written} new, {skipped} already there), "
          f"{ds.total_steps} steps, {len(ds.streams)} streams")
    return 0


if __name__ == "__main__":
    sys.exit(main())
