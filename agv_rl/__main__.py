import sys

from agv_rl.cli import main

sys.exit(main())
