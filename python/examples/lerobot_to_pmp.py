#!/usr/bin/env python3
"""Converts a LeRobot-style dataset (per-episode tables + meta/) into a pmp dataset.

    PYTHONPATH=build/python /usr/bin/python3 python/examples/lerobot_to_pmp.py LEROBOT_DIR OUT
        [--commit-every 10]

The layout is LeRobot's (v2): meta/info.json ({"fps", "features": {name: {"dtype", "shape"}}}),
meta/tasks.jsonl ({"task_index", "task"} per line), meta/episodes.jsonl ({"episode_index",
"tasks", "length"} per line) and one table per episode, data/chunk-XXX/episode_NNNNNN.<ext>,
with one row per frame. LeRobot writes the tables as Parquet; Parquet readers are not part of
this machine's Python, so the tables here are .npz files with the same columns (one array per
column, rows first). Swap `read_table` for pyarrow.parquet.read_table(...).to_pydict() to read
real Parquet files; everything else stays.

Field mapping (LeRobot column -> pmp stream):
    action                      -> actions                 (T, A)
    observation.state           -> state                   (T, D)
    observation.environment_state -> object_state          (T, E)
    observation.images.<cam>    -> rgb/<cam>               uint8 (T, H, W, 3), PNG
    timestamp (seconds)         -> timestamp               int64 nanoseconds
    task_index                  -> language segments: each run of one task over consecutive
                                   frames becomes a segment with the task's text
    frame_index, episode_index, index: checked (frames in order, the episode's own index), not
                                   stored
    any other numeric column    -> a stream of the same name with "." replaced by "/"
Episode keys are "episode_NNNNNN"; the metadata records the source, the LeRobot episode index,
fps and tasks. Re-running resumes: episodes the dataset holds are skipped.
"""

import argparse
import json
import sys
from pathlib import Path

import numpy as np

import pmp

CONSUMED = {"frame_index", "episode_index", "index", "task_index", "timestamp"}


def read_jsonl(path: Path):
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def read_table(path: Path) -> dict:
    """One episode's table: column name -> array with one row per frame."""
    with np.load(path, allow_pickle=False) as npz:
        return {name: npz[name] for name in npz.files}


def stream_name(column: str) -> str:
    if column == "action":
        return "actions"
    if column == "observation.state":
        return "state"
    if column == "observation.environment_state":
        return "object_state"
    if column.startswith("observation.images."):
        return "rgb/" + column[len("observation.images."):]
    return column.replace(".", "/")


def language_of(task_index: np.ndarray, tasks: dict) -> list:
    """Runs of one task over consecutive frames, as segments [start, end)."""
    segments, start = [], 0
    for t in range(1, len(task_index) + 1):
        if t == len(task_index) or task_index[t] != task_index[start]:
            text = tasks[int(task_index[start])]
            segments.append(pmp.LanguageSegment(start, t, text, text))
            start = t
    return segments


def convert_episode(table: dict, episode: dict, tasks: dict, fps: float, where: str):
    n = int(episode["length"])
    for column, values in table.items():
        if len(values) != n:
            raise ValueError(f"{where}: column '{column}' has {len(values)} rows, the episode "
                             f"{n} frames (meta/episodes.jsonl)")
    if "frame_index" in table and not np.array_equal(table["frame_index"], np.arange(n)):
        raise ValueError(f"{where}: frame_index is not 0..{n - 1} in order")
    if "episode_index" in table and (table["episode_index"] != episode["episode_index"]).any():
        raise ValueError(f"{where}: episode_index differs from {episode['episode_index']}")
    arrays = {stream_name(c): np.ascontiguousarray(v) for c, v in table.items()
              if c not in CONSUMED}
    seconds = table["timestamp"] if "timestamp" in table else np.arange(n) / fps
    arrays["timestamp"] = np.round(np.asarray(seconds, np.float64) * 1e9).astype(np.int64)
    language = language_of(table["task_index"], tasks) if "task_index" in table else []
    metadata = {"source": "lerobot", "lerobot_episode_index": int(episode["episode_index"]),
                "fps": fps, "tasks": list(episode.get("tasks", []))}
    return arrays, language, metadata


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("lerobot", type=Path, help="LeRobot-style dataset directory")
    p.add_argument("out", type=Path, help="pmp dataset directory to create or extend")
    p.add_argument("--commit-every", type=int, default=10,
                   help="commit after this many episodes (default 10)")
    args = p.parse_args(argv)

    meta = args.lerobot / "meta"
    try:
        info = json.loads((meta / "info.json").read_text())
        tasks = {int(t["task_index"]): t["task"] for t in read_jsonl(meta / "tasks.jsonl")}
        episodes = read_jsonl(meta / "episodes.jsonl")
    except (OSError, ValueError, KeyError) as e:
        print(f"lerobot_to_pmp: {meta}: {e}", file=sys.stderr)
        return 1
    fps = float(info.get("fps", 0)) or 1.0
    chunks = int(info.get("chunks_size", 1000))
    written = skipped = 0
    with pmp.DatasetWriter(args.out, commit_every_episodes=args.commit_every,
                           writer="lerobot_to_pmp.py") as w:
        for episode in episodes:
            i = int(episode["episode_index"])
            key = f"episode_{i:06d}"
            if w.has_episode(key):
                skipped += 1
                continue
            path = args.lerobot / "data" / f"chunk-{i // chunks:03d}" / f"episode_{i:06d}.npz"
            try:
                arrays, language, metadata = convert_episode(read_table(path), episode, tasks,
                                                             fps, str(path))
            except (OSError, ValueError, KeyError) as e:
                print(f"lerobot_to_pmp: {e}", file=sys.stderr)
                return 1
            w.declare_streams(arrays)  # checks later episodes match the first
            w.write_episode(key, arrays, metadata=metadata, language=language)
            written += 1
    ds = pmp.Dataset(args.out)
    print(f"{args.out}: {len(ds)} episodes ({written} new, {skipped} already there)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
