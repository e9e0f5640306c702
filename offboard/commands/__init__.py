"""The ``offboard`` commands that have a module of their own (``offboard plan``); the
others are in :mod:`offboard.cli` for now. A command reads files and prints; the code it
runs lives in the packages below it."""
