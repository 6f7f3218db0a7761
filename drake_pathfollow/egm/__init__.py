"""ABB Externally Guided Motion (EGM): messages, translators, the UDP transport, the
supervisor, the loop the robot's messages drive, the controller's lag model and a
controller emulator that speaks the protocol (see shared/EGM.md). It knows nothing of
the scenario: :mod:`drake_pathfollow.station` builds the EGM station from these pieces.

This package imports nothing itself, so :mod:`drake_pathfollow.egm.egm_lag` stays usable
without Drake (the controller emulator's process shares it).
"""
