"""``offboard``: the formation planner service (mission runner arrives with ``offboard fly``)."""

from __future__ import annotations

import argparse
import sys

__all__ = ["main"]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="offboard", description="Offboard formation planner.")
    p.add_argument("--version", action="store_true", help="print the version and exit")
    args = p.parse_args(argv)
    from offboard import __version__

    if args.version:
        print(__version__)
        return 0
    print("offboard: no command yet; fly the bundled SITL with "
          "'python -m sitl_sim.demo' (see README)", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main())
