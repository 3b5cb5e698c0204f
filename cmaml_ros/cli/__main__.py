import sys

from cmaml_ros.cli import main

sys.exit(main())
