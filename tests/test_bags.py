"""Bags: what the recorder writes opens in rosbags; `bag info` reads it back."""

import numpy as np
import pytest
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from cmaml_ros.bags.info import BagError, bag_info
from cmaml_ros.msgs_py import contract as C


def test_bag_info_counts_topics_episodes_and_tasks(tmp_path):
    ts = get_typestore(Stores.ROS2_JAZZY)
    JointState, Header, Time = (
        ts.types[t]
        for t in (
            "sensor_msgs/msg/JointState",
            "std_msgs/msg/Header",
            "builtin_interfaces/msg/Time",
        )
    )
    bag = tmp_path / "bag"
    with Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        step = w.add_connection("/step", "sensor_msgs/msg/JointState", typestore=ts)
        for episode in range(3):
            for k in range(5):
                stamp = (episode * 5 + k) * 20_000_000
                values = np.zeros(len(C.STEP_MSG_FIELDS))
                values[60 + C.STEP_FIELDS.index("episode")] = episode
                values[60 + C.STEP_FIELDS.index("task")] = 17 + episode % 2
                msg = JointState(
                    header=Header(stamp=Time(sec=0, nanosec=stamp), frame_id=""),
                    name=list(C.STEP_MSG_FIELDS),
                    position=values,
                    velocity=np.zeros(0),
                    effort=np.zeros(0),
                )
                w.write(step, stamp, ts.serialize_cdr(msg, "sensor_msgs/msg/JointState"))
    info = bag_info(bag)
    assert info["messages"] == 15
    assert info["topics"]["/step"] == {
        "type": "sensor_msgs/msg/JointState",
        "count": 15,
        "missing_frames": 0,
    }
    assert info["episodes"] == 3 and info["tasks"] == [17, 18]
    assert info["duration_s"] == pytest.approx(14 * 0.02)


def test_bag_info_refuses_what_is_not_a_bag(tmp_path):
    with pytest.raises(BagError, match="not a rosbag2 directory"):
        bag_info(tmp_path)
    (tmp_path / "metadata.yaml").write_text("rosbag2_bagfile_information: {version: 99}\n")
    (tmp_path / "x.mcap").write_bytes(b"not an mcap file")
    with pytest.raises(BagError, match="cannot open"):
        bag_info(tmp_path)
