# python -m cmaml_ros.bags.recorder --ros-args --params-file config/recorder.yaml
# Generated from the node's parameter dataclass by `cmaml-ros reference --write`;
# edit the dataclass, not this file (a test checks that they agree).
/**/recorder:
  ros__parameters:
    # bag directory (new; an existing one is refused; '': a new runs/bag_YYYY_MM_DD-HH_MM_SS
    # each run, as rosbag2 names its bags)
    out: ''
    # topics to record; [''] = all
    topics: ['']
    # how often to look for new topics (s) [0 .. inf]
    discover_s: 1.0
    # split at this many bytes; 0: never [0 .. inf]
    max_bag_size: 0
    # split after this many s; 0: never [0 .. inf]
    max_bag_duration: 0.0
    # MCAP chunk compression ('' = 'none') [ | none | zstd | lz4]
    compression: lz4
    # close and flush a chunk this often (s; > 0) [0 .. inf]
    flush_s: 0.5
    # chunk size (bytes; > 0) [0 .. inf]
    chunk_size: 1048576
    # pause after each batch taken (s) [0 .. inf]
    batch_s: 0.01
