"""What a run decides before any system is built: where it starts, whether the arm can
follow the path, how fast it may go and with which limits (:func:`PlanRun`)."""
