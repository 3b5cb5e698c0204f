"""Studies as data, apart from the algorithm: the study file (`study.py`), its runner
(`run.py`) and training and benchmark jobs (`jobs.py`), saved progress (`progress.py`), the
report (`report.py`), the statistics (`stats.py`: the one home of intervals), families of
meta-training seeds (`family.py`) and the figures (`plots.py`). ROS-free; torch and MuJoCo
load only where a run or a figure needs them."""
