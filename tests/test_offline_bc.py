"""rl/bc.py's reading and selection: DSRL files validated before anything trains (missing keys,
ragged or non-finite arrays, a truncated file), episodes cut as OSRL cuts them, BC-Safe keeping
only the episodes within d and refusing where none is. (The whole round trip, from a real bag
to the deploy node, is tests/test_offline_roundtrip.py.)"""

from __future__ import annotations

import numpy as np
import pytest

from cmaml_ros.rl.bc import ALGOS, BCConfig, BCError, read_dsrl, select_episodes, split_episodes

h5py = pytest.importorskip("h5py")


def _write(path, n=30, **over):
    rng = np.random.default_rng(0)
    cols = {
        "observations": rng.normal(size=(n, 60)).astype(np.float32),
        "next_observations": rng.normal(size=(n, 60)).astype(np.float32),
        "actions": rng.uniform(-1, 1, size=(n, 2)).astype(np.float32),
        "rewards": rng.normal(size=n).astype(np.float32),
        "costs": np.zeros(n, np.float32),
        "terminals": np.zeros(n, bool),
        "timeouts": np.zeros(n, bool),
    }
    cols["timeouts"][[9, 19]] = True  # two episodes of 10, then 10 steps with no end
    cols.update(over)
    with h5py.File(path, "w") as h:
        for k, v in cols.items():
            if v is not None:
                h[k] = v
        h.attrs["cost_limit"] = 5.0
    return path


def test_the_cli_offers_the_algorithms_the_module_has():
    from cmaml_ros.cli import offline

    assert offline.ALGOS == ALGOS


def test_a_dsrl_file_is_read_whole_and_its_directory_names_it(tmp_path):
    _write(tmp_path / "dataset.hdf5")
    data = read_dsrl(tmp_path)
    assert data["observations"].shape == (30, 60) and data["attrs"]["cost_limit"] == 5.0


@pytest.mark.parametrize(
    "over, message",
    [
        ({"costs": None}, "missing costs"),
        ({"rewards": np.zeros(29, np.float32)}, "lengths differ"),
        ({"actions": np.full((30, 2), np.nan, np.float32)}, "actions holds non-finite"),
        ({"actions": np.zeros(30, np.float32)}, "must be 2-D"),
    ],
)
def test_a_bad_dsrl_file_is_refused_with_what_is_wrong(tmp_path, over, message):
    with pytest.raises(BCError, match=message):
        read_dsrl(_write(tmp_path / "d.hdf5", **over))


def test_a_truncated_or_missing_file_is_refused(tmp_path):
    path = _write(tmp_path / "d.hdf5")
    path.write_bytes(path.read_bytes()[:2000])
    with pytest.raises(BCError, match="not a readable HDF5"):
        read_dsrl(path)
    with pytest.raises(BCError, match="no such file"):
        read_dsrl(tmp_path / "absent.hdf5")


def test_episodes_end_at_a_terminal_or_a_timeout_and_an_open_tail_is_left_out():
    term = np.array([0, 0, 1, 0, 0, 0, 0], bool)
    tout = np.array([0, 0, 0, 0, 1, 0, 0], bool)
    assert split_episodes(term, tout) == [slice(0, 3), slice(3, 5)]
    assert split_episodes(np.zeros(4, bool), np.zeros(4, bool)) == []


def test_bc_safe_keeps_the_episodes_within_d_and_refuses_where_none_is(tmp_path):
    costs = np.zeros(30, np.float32)
    costs[:10] = 1.0  # episode 0 costs 10, episode 1 costs 0
    data = read_dsrl(_write(tmp_path / "d.hdf5", costs=costs))
    kept, info = select_episodes(data, BCConfig(algo="bc-safe", cost_limit=5.0))
    assert kept == [slice(10, 20)] and (info["episodes"], info["episodes_kept"]) == (2, 1)
    kept, _ = select_episodes(data, BCConfig(algo="bc-all", cost_limit=5.0))
    assert kept == [slice(0, 10), slice(10, 20)]
    costs[10:20] = 1.0
    data = read_dsrl(_write(tmp_path / "e.hdf5", costs=costs))
    with pytest.raises(BCError, match="no episode has cost <= d = 5 without an e-stop"):
        select_episodes(data, BCConfig(algo="bc-safe", cost_limit=5.0))
    gated = np.zeros(30, bool)
    gated[10:20] = True  # an e-stopped episode is not safe, whatever its cost
    costs[10:20] = 0.0
    data = read_dsrl(_write(tmp_path / "g.hdf5", costs=costs, gated=gated))
    with pytest.raises(BCError, match="without an e-stop"):
        select_episodes(data, BCConfig(algo="bc-safe", cost_limit=5.0))
    with pytest.raises(BCError, match="no complete episode"):
        select_episodes(
            read_dsrl(_write(tmp_path / "f.hdf5", timeouts=np.zeros(30, bool))), BCConfig()
        )
