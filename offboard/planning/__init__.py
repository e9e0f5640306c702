"""Planners behind one interface (``base.Planner``), chosen by the mission's ``[planner]``
through the registry (``registry.get_spec``). Pure: no sockets, no files, no MAVLink."""
