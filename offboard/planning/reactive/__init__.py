"""Seed 004's three collision-avoidance methods as planners: ``geometric`` (point of
closest approach and miss distance), ``repulsion`` (velocity-dependent repulsive
forces) and ``astar`` (grid path re-planning), each on a spline reference that every
vehicle follows (its formation slot's, or its own route's)."""
