"""Pure pieces shared by the planner service and the bundled simulator: the mission file's
shared tables (``missionfile``, ``config``), world geometry (``geometry``), geodesy
(``geodesy``), the MAVLink 2 wire codec (``mavwire``) and airframes (``airframe``).

Nothing here imports the rest of ``offboard``; ``sitl_sim`` imports only this package."""
