"""``python -m training --config FILE``: the same as ``agv-rl train``."""

import sys

from agv_rl.cli import main

sys.exit(main(["train", *sys.argv[1:]]))
