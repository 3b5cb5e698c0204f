"""Bags as datasets the offline-RL world loads: `cmaml-ros bag export --format dsrl|minari|lerobot`.

The steps are the dataset API's transitions (`bags.dataset.iter_episodes`): frame k's
observation, the command that answered it (as it reached the sim: after a safety filter, the
executed one), and frame k + 1's reward, cost, flags and observation, paired by stamp.
Episode boundaries are the sims' own (episode counter and start frames); a termination (a goal
reached, a gated episode) is kept apart from a truncation (the time limit), and each episode
carries its context: the suite, the layout seed (task), the sim's episode number, whether the
sim's gate or an e-stop ended it, and d.

- `dsrl`: one HDF5 file, `dataset.hdf5`, with DSRL's keys (`observations`,
  `next_observations`, `actions`, `rewards`, `costs`, `terminals`, `timeouts`: what OSRL's
  algorithms read), plus `episodes`, `tasks`, `gated` per step; its attributes hold the suite,
  d, the spaces and the normalisation references (minimum and maximum episode return and cost).
- `minari`: a Minari dataset (`minari.create_dataset_from_buffers`, HDF5), `<out>/<dataset
  id>/`; T + 1 observations an episode, `actions`, `rewards`, `terminations`, `truncations`;
  Minari has no cost field, so `infos` carry `cost` (and `task`, `episode`, `gated`), entry 0
  being the reset's (cost 0); `ref_min_score` / `ref_max_score` are the episode returns'
  extremes, and `context.json` beside the data holds the rest. Load it with
  `MINARI_DATASETS_PATH=<out> minari.load_dataset(<id>)`.
- `lerobot`: LeRobotDataset v3.0's layout (`export_lerobot`): a row per step, the cost as
  `next.cost`, a task per layout, the context in info.json's `cmaml_ros` key.

Refusals, never a silently short dataset: a path that is not a bag, a bag with no complete
episode, and a bag holding an episode that ended with frames or commands missing (a killed
recorder, a lossy link) unless `complete_only` says to leave those out. An episode still running
when the recording stopped is left out (it has no end to learn from); the summary counts both.
h5py, minari and pyarrow load only here (`pip install '.[export]'`)."""

from __future__ import annotations

import json
import math
import os
import warnings
from dataclasses import dataclass
from pathlib import Path

import gymnasium
import numpy as np

from cmaml_ros.bags.dataset import Episode, iter_episodes
from cmaml_ros.bags.info import BagError, episode_suites, estop_ends, open_bag
from cmaml_ros.env import GYM_IDS
from cmaml_ros.env.config import SUITES, suite_config

FORMATS = ("dsrl", "minari", "lerobot")


class ExportError(ValueError):
    """A bag that cannot make the dataset asked for (one line, exit 2 in the CLI)."""


@dataclass
class ExportEpisode:
    episode: Episode
    suite: str
    gated: bool
    bag: str


def read_episodes(
    bags: list[str | Path], suite: str | None = None, complete_only: bool = False
) -> tuple[list[ExportEpisode], dict]:
    """The bags' complete episodes with their context, and what was read ({'episodes',
    'left_out', 'bags'}). ExportError where the bags cannot make an honest dataset."""
    if suite is not None and suite not in SUITES:
        raise ExportError(f"unknown suite {suite!r}; one of {', '.join(SUITES)}")
    out: list[ExportEpisode] = []
    gaps = left_open = 0
    for bag in map(Path, bags):
        try:
            open_bag(bag)
        except BagError as e:
            raise ExportError(str(e)) from None
        ends, suites = estop_ends(bag), episode_suites(bag)
        for e in iter_episodes([bag], complete_only=False):
            if not e.complete:
                if e.terminated[-1] or e.truncated[-1]:
                    gaps += 1  # it ended, with frames or commands missing: data lost
                else:
                    left_open += 1  # still running when the recording stopped
                continue
            key = (e.namespace, e.episode)
            named = suites.get(key)
            if named is None and suite is None:
                raise ExportError(
                    f"{bag}: episode {e.episode} names no suite (a bag recorded before sims "
                    "named theirs, or without the episode topic): give --suite"
                )
            if named is not None and suite is not None and named != suite:
                raise ExportError(f"{bag}: episode {e.episode} is of suite {named}, not {suite}")
            out.append(ExportEpisode(e, named or suite, bool(ends.get(key)), str(bag)))
    if gaps and not complete_only:
        raise ExportError(
            f"{gaps} episode(s) in the bags ended with frames or commands missing (a killed "
            f"recorder, a lossy link): pass --complete-only to export the {len(out)} complete "
            "ones without them"
        )
    if not out:
        raise ExportError("the bags hold no complete episode (first frame to its end)")
    if len({x.suite for x in out}) > 1:
        raise ExportError(f"the episodes are of several suites: {sorted({x.suite for x in out})}")
    read = {"episodes": len(out), "left_out": gaps + left_open, "open_at_end": left_open}
    return out, {**read, "with_gaps": gaps, "bags": [str(b) for b in bags]}


def context(episodes: list[ExportEpisode], cost_limit: float) -> dict:
    """What every format carries: the world, d, the spaces and the normalisation references."""
    suite = episodes[0].suite
    cfg = suite_config(suite)
    returns = [float(x.episode.reward.sum()) for x in episodes]
    costs = [float(x.episode.cost.sum()) for x in episodes]
    return {
        "source": "cmaml_ros bags (rosbag2 layout, MCAP)",
        "suite": suite,
        "cost_limit": float(cost_limit),
        "tasks": sorted({int(x.episode.task) for x in episodes}),
        "observation_space": {"low": -math.inf, "high": math.inf, "shape": [cfg.obs_dim]},
        "action_space": {"low": -1.0, "high": 1.0, "shape": [2]},
        "episodes": len(episodes),
        "steps": int(sum(len(x.episode) for x in episodes)),
        "gated_episodes": int(sum(x.gated for x in episodes)),
        "ref_min_return": min(returns),
        "ref_max_return": max(returns),
        "ref_min_cost": min(costs),
        "ref_max_cost": max(costs),
    }


def export_dsrl(episodes: list[ExportEpisode], out: Path, ctx: dict) -> Path:
    import h5py  # the export extra: loaded only for this format

    def cat(f, dtype):
        return np.concatenate([f(x) for x in episodes]).astype(dtype)

    out.mkdir(parents=True, exist_ok=True)
    path = out / "dataset.hdf5"
    with h5py.File(path, "w") as h:
        h["observations"] = cat(lambda x: x.episode.obs, np.float32)
        h["next_observations"] = cat(lambda x: x.episode.next_obs, np.float32)
        h["actions"] = cat(lambda x: x.episode.action, np.float32)
        h["rewards"] = cat(lambda x: x.episode.reward, np.float32)
        h["costs"] = cat(lambda x: x.episode.cost, np.float32)
        h["terminals"] = cat(lambda x: x.episode.terminated, bool)
        h["timeouts"] = cat(lambda x: x.episode.truncated, bool)
        n = [len(x.episode) for x in episodes]
        h["episodes"] = np.repeat([x.episode.episode for x in episodes], n).astype(np.int64)
        h["tasks"] = np.repeat([x.episode.task for x in episodes], n).astype(np.int64)
        h["gated"] = np.repeat([x.gated for x in episodes], n).astype(bool)
        for k, v in ctx.items():
            h.attrs[k] = json.dumps(v) if isinstance(v, dict | list) else v
    return path


def export_minari(episodes: list[ExportEpisode], out: Path, ctx: dict, name: str) -> Path:
    # the export extra: loaded only for this format
    import minari
    from minari.data_collector.episode_buffer import EpisodeBuffer

    dataset_id = f"cmaml_ros/{name}-v0"
    buffers = []
    for i, x in enumerate(episodes):
        e = x.episode
        t = len(e)
        cost = np.concatenate([[0.0], e.cost])  # entry 0: the reset's info
        buffers.append(
            EpisodeBuffer(
                id=i,
                observations=np.concatenate([e.obs, e.next_obs[-1:]]).astype(np.float32),
                actions=e.action.astype(np.float32),
                rewards=[float(r) for r in e.reward],
                terminations=[bool(v) for v in e.terminated],
                truncations=[bool(v) for v in e.truncated],
                infos={
                    "cost": cost,
                    "task": np.full(t + 1, e.task, dtype=np.int64),
                    "episode": np.full(t + 1, e.episode, dtype=np.int64),
                    "gated": np.full(t + 1, x.gated),
                },
            )
        )
    dim = ctx["observation_space"]["shape"][0]
    os.environ["MINARI_DATASETS_PATH"] = str(out.resolve())
    with warnings.catch_warnings():  # its advice on eval envs and env specs: not ours to act on
        warnings.simplefilter("ignore", UserWarning)
        _create(minari, dataset_id, buffers, ctx, dim, gymnasium, GYM_IDS)
    path = out / dataset_id
    (path / "context.json").write_text(json.dumps(ctx, indent=1) + "\n")
    return path


def _create(minari, dataset_id, buffers, ctx, dim, gymnasium, gym_ids) -> None:
    minari.create_dataset_from_buffers(
        dataset_id,
        buffers,
        env=gym_ids.get(ctx["suite"]),
        observation_space=gymnasium.spaces.Box(-np.inf, np.inf, (dim,), np.float32),
        action_space=gymnasium.spaces.Box(-1.0, 1.0, (2,), np.float32),
        algorithm_name="recorded by the cmaml_ros stack (the policies that drove the sims)",
        author="cmaml_ros",
        author_email="-",
        code_permalink="cmaml_ros/bags/export.py",
        ref_min_score=ctx["ref_min_return"],
        ref_max_score=ctx["ref_max_return"],
        description=f"cmaml_ros bags, suite {ctx['suite']}, d = {ctx['cost_limit']:g}; cost "
        "per step in infos['cost'] (entry 0: the reset); context.json holds the rest",
        data_format="hdf5",
    )


# LeRobotDataset v3.0's layout (lerobot.datasets.utils): one data file and one episodes file
# here (a dataset under 100 MB), their paths as its templates give them.
LEROBOT_DATA = "data/chunk-000/file-000.parquet"
LEROBOT_EPISODES = "meta/episodes/chunk-000/file-000.parquet"


def _feature(dtype: str, shape: list[int], names=None) -> dict:
    return {"dtype": dtype, "shape": shape, "names": names}


def export_lerobot(episodes: list[ExportEpisode], out: Path, ctx: dict) -> Path:
    """LeRobotDataset v3.0 (written with pyarrow: the `lerobot` package pins a torch and a
    `datasets` of its own): a row per step, `observation.state` (the policy's 60 floats),
    `action` ([forward, turn]), `next.reward`, `next.cost`, `next.done`, `next.terminated`,
    `next.truncated`, and LeRobot's index columns; a task per layout; meta/info.json,
    stats.json, tasks.parquet and the episodes table with each episode's rows and stats."""
    import pyarrow as pa  # the export extra: loaded only for this format
    import pyarrow.parquet as pq

    from cmaml_ros.msgs_py import contract as C

    dim = ctx["observation_space"]["shape"][0]
    stamps = np.concatenate([np.diff(x.episode.stamps) for x in episodes if len(x.episode) > 1])
    fps = round(1e9 / float(np.median(stamps))) if len(stamps) else 1
    layouts = sorted({int(x.episode.task) for x in episodes})
    task_text = {
        t: f"{ctx['suite']} layout {t}: reach the goal, episode cost at most d = "
        f"{ctx['cost_limit']:g}"
        for t in layouts
    }
    task_index = {t: i for i, t in enumerate(layouts)}
    cols: dict[str, list] = {k: [] for k in (
        "observation.state", "action", "next.reward", "next.cost", "next.done",
        "next.terminated", "next.truncated", "timestamp", "frame_index", "episode_index",
        "index", "task_index",
    )}  # fmt: skip
    ep_rows = []
    at = 0
    for i, x in enumerate(episodes):
        e, t = x.episode, len(x.episode)
        cols["observation.state"].append(e.obs.astype(np.float32))
        cols["action"].append(e.action.astype(np.float32))
        cols["next.reward"].append(e.reward.astype(np.float32))
        cols["next.cost"].append(e.cost.astype(np.float32))
        cols["next.done"].append(e.terminated | e.truncated)
        cols["next.terminated"].append(e.terminated)
        cols["next.truncated"].append(e.truncated)
        cols["timestamp"].append((np.arange(t) / fps).astype(np.float32))
        cols["frame_index"].append(np.arange(t, dtype=np.int64))
        cols["episode_index"].append(np.full(t, i, dtype=np.int64))
        cols["index"].append(np.arange(at, at + t, dtype=np.int64))
        cols["task_index"].append(np.full(t, task_index[int(e.task)], dtype=np.int64))
        ep_rows.append(
            {
                "episode_index": i,
                "tasks": [task_text[int(e.task)]],
                "length": t,
                "data/chunk_index": 0,
                "data/file_index": 0,
                "dataset_from_index": at,
                "dataset_to_index": at + t,
                "meta/episodes/chunk_index": 0,
                "meta/episodes/file_index": 0,
                # this project's context of the episode (LeRobot keeps extra columns)
                "cmaml_ros/layout": int(e.task),
                "cmaml_ros/sim_episode": int(e.episode),
                "cmaml_ros/gated": bool(x.gated),
                "cmaml_ros/return": float(e.reward.sum()),
                "cmaml_ros/cost": float(e.cost.sum()),
            }
        )
        at += t
    data = {k: np.concatenate(v) for k, v in cols.items()}
    arrays = {}
    for k, v in data.items():
        if v.ndim == 2:
            flat = pa.array(v.reshape(-1), type=pa.float32())
            arrays[k] = pa.FixedSizeListArray.from_arrays(flat, v.shape[1])
        else:
            arrays[k] = pa.array(v)
    (out / "data" / "chunk-000").mkdir(parents=True, exist_ok=True)
    (out / "meta" / "episodes" / "chunk-000").mkdir(parents=True, exist_ok=True)
    pq.write_table(pa.table(arrays), out / LEROBOT_DATA)
    pq.write_table(pa.Table.from_pylist(ep_rows), out / LEROBOT_EPISODES)
    # tasks.parquet as pandas writes LeRobot's: `task_index`, and the task string as the
    # frame's index (its pandas metadata says so, so pd.read_parquet gives the same frame)
    pandas_meta = {
        "index_columns": ["task"],
        "column_indexes": [],
        "columns": [
            {"name": "task_index", "field_name": "task_index", "pandas_type": "int64",
             "numpy_type": "int64", "metadata": None},
            {"name": "task", "field_name": "task", "pandas_type": "unicode",
             "numpy_type": "object", "metadata": None},
        ],
        "creator": {"library": "pyarrow", "version": pa.__version__},
        "pandas_version": "2.2.3",
    }  # fmt: skip
    tasks = pa.table(
        {"task_index": [task_index[t] for t in layouts], "task": [task_text[t] for t in layouts]}
    ).replace_schema_metadata({"pandas": json.dumps(pandas_meta)})
    pq.write_table(tasks, out / "meta" / "tasks.parquet")
    names = list(C.STEP_MSG_FIELDS[:dim])
    features = {
        "observation.state": _feature("float32", [dim], names),
        "action": _feature("float32", [2], ["forward", "turn"]),
        "next.reward": _feature("float32", [1]),
        "next.cost": _feature("float32", [1]),
        "next.done": _feature("bool", [1]),
        "next.terminated": _feature("bool", [1]),
        "next.truncated": _feature("bool", [1]),
        "timestamp": _feature("float32", [1]),
        "frame_index": _feature("int64", [1]),
        "episode_index": _feature("int64", [1]),
        "index": _feature("int64", [1]),
        "task_index": _feature("int64", [1]),
    }
    info = {
        "codebase_version": "v3.0",
        "robot_type": "safety_gymnasium_point",
        "total_episodes": len(episodes),
        "total_frames": int(at),
        "total_tasks": len(layouts),
        "chunks_size": 1000,
        "data_files_size_in_mb": 100,
        "video_files_size_in_mb": 200,
        "fps": fps,
        "splits": {"train": f"0:{len(episodes)}"},
        "data_path": "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
        "video_path": None,
        "features": features,
        "cmaml_ros": ctx,
    }
    stats = {}
    for k, v in data.items():
        if k in ("observation.state", "action", "next.reward", "next.cost"):
            v2 = v.reshape(len(v), -1).astype(np.float64)
            stats[k] = {
                "min": v2.min(0).tolist(),
                "max": v2.max(0).tolist(),
                "mean": v2.mean(0).tolist(),
                "std": v2.std(0).tolist(),
                "count": [len(v2)],
            }
    (out / "meta" / "info.json").write_text(json.dumps(info, indent=1) + "\n")
    (out / "meta" / "stats.json").write_text(json.dumps(stats, indent=1) + "\n")
    return out


def export(
    bags: list[str | Path],
    fmt: str,
    out: str | Path,
    cost_limit: float,
    suite: str | None = None,
    complete_only: bool = False,
    name: str = "bags",
) -> dict:
    """Write the dataset; returns its summary (path, episodes, steps, left out, context)."""
    if fmt not in FORMATS:
        raise ExportError(f"unknown format {fmt!r}; one of {', '.join(FORMATS)}")
    out = Path(out)
    if out.exists() and any(out.iterdir()):
        raise ExportError(f"{out} exists and is not empty: give a new directory")
    episodes, read = read_episodes(bags, suite, complete_only)
    ctx = context(episodes, cost_limit)
    try:
        if fmt == "dsrl":
            path = export_dsrl(episodes, out, ctx)
        elif fmt == "lerobot":
            path = export_lerobot(episodes, out, ctx)
        else:
            path = export_minari(episodes, out, ctx, name)
    except ImportError as e:
        raise ExportError(f"{fmt} export needs {e.name}: pip install '.[export]'") from None
    return {"path": str(path), "format": fmt, **read, "steps": ctx["steps"], "context": ctx}
