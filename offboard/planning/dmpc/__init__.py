"""Seed 000: distributed receding-horizon MPC on OSQP."""
