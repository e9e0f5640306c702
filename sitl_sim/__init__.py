"""sitl_sim: N PX4-like quadrotors in one process, each with a MAVLink endpoint."""

__version__ = "0.1.0"
