"""Replay of recorded flights: the summary of a log (summary.py)."""
