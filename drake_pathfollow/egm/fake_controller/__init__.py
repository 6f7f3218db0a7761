"""``fake-controller``: a separate process that plays the ABB controller over EGM (UDP),
for the PC's loop to run against without a robot.

The parts, one job each:

- :mod:`~drake_pathfollow.egm.fake_controller.config`: what a session does
  (:class:`FakeControllerConfig`, checked on construction);
- :mod:`~drake_pathfollow.egm.fake_controller.controller`: the controller itself, one
  EGM cycle at a time or in real time (:class:`FakeController`);
- :mod:`~drake_pathfollow.egm.fake_controller.network`: the simulated network its
  datagrams go out through, and the drain of a socket;
- :mod:`~drake_pathfollow.egm.fake_controller.faults`: the timed faults it injects;
- :mod:`~drake_pathfollow.egm.fake_controller.cycle_log`: its per-cycle CSV log;
- :mod:`~drake_pathfollow.egm.fake_controller.summary`: a session's counters and the
  summary line printed at the end;
- :mod:`~drake_pathfollow.egm.fake_controller.cli`: the command line, also the
  ``drake-pathfollow fake-controller`` command; ``python -m
  drake_pathfollow.egm.fake_controller`` runs it.
"""
