"""A safety layer under the policy (ROS-free): an action-conditioned safety critic trained
offline from recorded episodes (`risk.py`) and the filters between the policy's command and
the robot (`filters.py`): the lidar-only rule, the baseline, and the critic's."""
