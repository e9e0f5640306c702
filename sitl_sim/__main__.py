import sys

from sitl_sim.cli import main

sys.exit(main())
