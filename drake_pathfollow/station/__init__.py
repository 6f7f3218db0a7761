"""The stations that move the arm, with the same ports: the simulated ABB controller
(SimEgmRobot) and the real one over EGM. Build one with
:func:`drake_pathfollow.station.make_station.MakeStation`, which returns its diagram and
a handle on what differs between them (:mod:`~drake_pathfollow.station.station_handle`).

The only package that knows the scenario's station kinds: everything above asks the
handle or :func:`~drake_pathfollow.station.profile.StationProfileOf`.
"""
