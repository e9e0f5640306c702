"""The ``offboard`` commands, one module each: ``fly``, ``evaluate``, ``replay``,
``report`` and ``plan``. Each module has ``add_parser(sub)``, which adds its subcommand and
options, and ``<name>_command(args)``, which runs it and returns the exit code;
:mod:`offboard.cli` assembles them. A command reads files and prints; the code it runs
lives in the packages below it."""
