"""Runs of a scenario: in simulation (``simulate``), on the robot (``run``), the
comparison of controllers, and what the notebooks share."""
