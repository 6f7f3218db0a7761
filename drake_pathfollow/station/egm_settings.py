"""A scenario's ``EgmStation`` as the EGM layer's plain settings: the one place they are
read from the scenario.

:mod:`drake_pathfollow.egm` is the lower layer: its supervisor, UDP transport and driven
loop take plain values and know nothing of the scenario's YAML dataclasses. These
functions translate.
"""

from drake_pathfollow.egm.driven_loop import DrivenLoopSettings
from drake_pathfollow.egm.supervisor import SupervisorSettings
from drake_pathfollow.egm.udp_transport import EgmUdpTransport
from drake_pathfollow.scenario import EgmStation

__all__ = ["DrivenLoopSettingsFromScenario", "OpenEgmTransport",
           "SupervisorSettingsFromScenario"]


def SupervisorSettingsFromScenario(config: EgmStation) -> SupervisorSettings:
    """The EgmSupervisor's settings of a scenario's ``station``."""
    return SupervisorSettings(
        period=config.egm_period,
        watchdog_timeout=config.watchdog_timeout,
        abort_timeout=config.abort_timeout,
        max_missed_cycles=config.max_missed_cycles,
        resume_after_silence=config.resume_after_silence,
        feedback_limit_margin=config.feedback_limit_margin,
        max_following_error=config.max_following_error,
        max_joint_speed=config.max_joint_speed,
        following_lag=config.following_lag)


def DrivenLoopSettingsFromScenario(config: EgmStation) -> DrivenLoopSettings:
    """The EgmDrivenLoop's settings of a scenario's ``station``."""
    return DrivenLoopSettings(period=config.egm_period,
                              watchdog_timeout=config.watchdog_timeout,
                              abort_timeout=config.abort_timeout,
                              max_missed_cycles=config.max_missed_cycles)


def OpenEgmTransport(config: EgmStation, **kwargs) -> EgmUdpTransport:
    """The UDP transport of a scenario's ``station``, open (keyword arguments of
    EgmUdpTransport override). Its ``max_seqno_gap`` is ``abort_timeout`` in cycles."""
    arguments = {
        "listen_host": config.listen_host,
        "listen_port": config.listen_port,
        "controller_host": config.controller_host,
        "controller_port": config.controller_port,
        "max_datagram_bytes": config.max_datagram_bytes,
        # round() of a float is an int.
        "max_seqno_gap": max(1, round(float(config.abort_timeout)
                                      / float(config.egm_period))),
    }
    arguments.update(kwargs)
    return EgmUdpTransport(**arguments)
