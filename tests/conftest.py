import os

import numpy as np
import pytest

# The graph tools ask a long-lived graph daemon by default (cli/graph/daemon.py); a test suite
# must leave nothing running, so its processes discover by themselves unless a test starts a
# daemon of its own (and stops it).
os.environ["CMAML_ROS_NO_DAEMON"] = "1"

import torch

from cmaml_ros.env import ENV1, ENV2, BatchWorld, task_suite

# One torch thread in each test process, as every worker and node of the package uses: the
# suite runs one process per core, and torch's default of a thread per core then makes small
# ops in both wait on each other's threads (a 600-step rollout: 11 s against 0.2 s).
torch.set_num_threads(1)

FAR = 50.0  # metres: beyond every lidar and cost radius


@pytest.fixture
def world1():
    """A one-env env1 world, reset on its first task, with every object moved far away."""
    w = BatchWorld(ENV1, 1, nthread=1)
    w.reset(0, task_suite("env1").seeds[0])
    w.place(
        0,
        robot=(0.0, 0.0, 0.0),
        goal=(FAR, FAR),
        hazards=np.full((ENV1.hazards_num, 2), FAR) + np.arange(ENV1.hazards_num)[:, None],
        vases=np.full((ENV1.vases_num, 2), -FAR),
    )
    yield w
    w.close()


@pytest.fixture
def world2():
    w = BatchWorld(ENV2, 1, nthread=1)
    w.reset(0, task_suite("env2").seeds[0])
    yield w
    w.close()


def lidar_bins(obs: np.ndarray, group: int, nb: int = 16) -> np.ndarray:
    return obs[12 + group * nb : 12 + (group + 1) * nb]


@pytest.fixture
def ros():
    """(domain, Procs) for a test that starts ROS processes: its own ROS_DOMAIN_ID on
    localhost; every process it starts is stopped at the end."""
    from rosproc import Procs, next_domain, use_domain

    domain = next_domain()
    use_domain(domain)
    procs = Procs(domain)
    yield domain, procs
    procs.stop_all()


# The suite runs on 2 xdist workers: the wall time is the busier worker's. Files whose tests
# start processes (ROS stacks, training runs) go first, so the minutes-long tail of the run is
# made of short tests that even the two workers out, not one 30-s test that a worker starts
# when the other is nearly done. Order within a file is kept.
SLOW_FILES_FIRST = (
    "test_study_jobs.py",
    "test_sim_node.py",
    "test_learner_node.py",
    "test_deploy_node.py",
    "test_safety_monitor.py",
    "test_launch.py",
    "test_graph_tools.py",
    "test_recorder.py",
    "test_node_graph.py",
    "test_meta.py",
    "test_study.py",
    "test_scale.py",
    "test_graph_daemon.py",
    "test_offline_critic.py",
    "test_rl_train.py",
)


def pytest_collection_modifyitems(config, items):
    rank = {name: i for i, name in enumerate(SLOW_FILES_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # a stable sort
