"""offboard: formation planner service for quadrotors over MAVLink."""

__version__ = "0.1.0"
