"""The only part of ``offboard`` that holds the bundled simulator: the lockstep harness
(``lockstep``), the in-memory network it runs on (``memory``) and the judge of a flight
on the simulator's truth (``truth``). The CLI loads it only for ``--lockstep`` and
``--sitl``; nothing else of the service imports it."""
