"""Why a flight's sequence stopped, beside the link's :class:`~offboard.link.base.LinkLost`
and :class:`~offboard.link.base.CommandError` and the runner's
:class:`~offboard.safety.runner.PlannerFault`."""

from __future__ import annotations

__all__ = ["StopRequested", "FleetError", "TakeoverRefused", "LeftOffboard"]


class StopRequested(RuntimeError):
    """The user asked the fleet to stop (Ctrl-C)."""


class FleetError(RuntimeError):
    """A sequencing step failed; the message names the vehicle and the step."""


class TakeoverRefused(FleetError):
    """A vehicle was already armed or flying: the service sends it nothing."""


class LeftOffboard(FleetError):
    """In the mission, a vehicle left offboard for another mode (its pilot's switch, or
    its autopilot's own failsafe): it is not the service's to fly any more."""
