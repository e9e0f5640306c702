import sys

from offboard.cli import main

sys.exit(main())
