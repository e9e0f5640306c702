"""The only part of ``offboard`` that holds the bundled simulator: the lockstep harness
(``lockstep``), the in-memory network it runs on (``memory``), the judge of a flight on
the simulator's truth (``truth``), the suite evaluation (``evaluate``) and the simulator
as a child process for ``--sitl`` (``sitl_child``, which runs it as a separate program
and imports none of it). The commands load it only for ``--lockstep``, ``--sitl`` and
``offboard evaluate``; nothing else of the service imports it."""
