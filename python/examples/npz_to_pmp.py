#!/usr/bin/env python3
"""Converts a directory of per-episode .npz files into a pmp dataset.

    PYTHONPATH=build/python /usr/bin/python3 python/examples/npz_to_pmp.py EPISODES_DIR OUT
        [--commit-every 10] [--codec rgb/front=jpeg ...]

Each EPISODES_DIR/<key>.npz is one episode (its key is the file name without .npz). Every
array in it is one stream of shape (T, ...), named by its key in the archive: "actions",
"rgb/front" (np.savez(path, **{"rgb/front": frames}) stores the slash), "depth/front", ...
All arrays of an episode must hold the same T. An optional string array "metadata" holds the
episode's metadata as JSON text. Streams are declared from the first episode with
DatasetWriter.declare_streams (PNG for rgb/<cam>, zstd + shuffle for floats); --codec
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


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("episodes", type=Path, help="directory of <key>.npz files")
    p.add_argument("out", type=Path, help="dataset directory to create or extend")
    p.add_argument("--commit-every", type=int, default=10,
                   help="commit after this many episodes (default 10)")
    p.add_argument("--codec", action="append", default=[], metavar="STREAM=CODEC",
                   help="codec of one stream, e.g. rgb/front=jpeg (repeatable)")
    args = p.parse_args(argv)

    codecs = dict(c.split("=", 1) for c in args.codec)
    files = sorted(args.episodes.glob("*.npz"))
    if not files:
        print(f"npz_to_pmp: no .npz files in {args.episodes}", file=sys.stderr)
        return 1
    written = skipped = 0
    with pmp.DatasetWriter(args.out, commit_every_episodes=args.commit_every,
                           writer="npz_to_pmp.py") as w:
        for path in files:
            key = path.stem
            if w.has_episode(key):
                skipped += 1
                continue
            with np.load(path, allow_pickle=False) as npz:
                arrays = {name: npz[name] for name in npz.files if name != "metadata"}
                metadata = json.loads(str(npz["metadata"])) if "metadata" in npz.files else {}
            metadata.setdefault("source", str(path.name))
            w.declare_streams(arrays, codecs=codecs)  # checks later episodes match the first
            w.write_episode(key, arrays, metadata=metadata)
            written += 1
    ds = pmp.Dataset(args.out)
    print(f"{args.out}: {len(ds)} episodes ({written} new, {skipped} already there), "
          f"{ds.total_steps} steps, {len(ds.streams)} streams")
    return 0


if __name__ == "__main__":
    sys.exit(main())
