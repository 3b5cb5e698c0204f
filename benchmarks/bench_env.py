"""Simulation throughput and reset cost (`make bench`): wraps `cmaml-ros bench env`."""

import sys

from cmaml_ros.cli import main

if __name__ == "__main__":
    sys.exit(main(["bench", "env", *sys.argv[1:]]))
