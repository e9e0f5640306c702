"""Trajectory optimisation before take-off, and the planner that flies its plans.

Pseudospectral collocation on CasADi with IPOPT: Legendre-Gauss (seed 001) and
Legendre-Gauss-Radau with hp-adaptive mesh refinement (seed 003), the fleet's problems
(a rigid leader-follower formation at a fixed time; a minimum-time reconfiguration), the
plan file, its independent verification and the ``trajectory`` planner.

Modules (the heavy ones load CasADi; nothing is imported here, so that reading a mission
loads only :mod:`~offboard.planning.trajopt.params`):

* ``collocation``: LG and LGR points, weights, differentiation and integration matrices
* ``mesh``, ``problem``, ``transcription``: an optimal control problem as one NLP
* ``adaptive``: the error estimate and the hp refinement loop
* ``model``: the 12-state quadrotor the plans are made on
* ``formulation``: seeds 001 and 003 as problems; ``offline``: a mission solved into a plan
* ``planfile``, ``verify``, ``planner``; ``offboard plan`` is :mod:`offboard.commands.plan`
"""
