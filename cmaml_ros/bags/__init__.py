"""MCAP (rosbag2 layout) recording."""
