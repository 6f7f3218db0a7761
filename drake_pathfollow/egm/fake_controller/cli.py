"""The fake controller's command line: its options (times in ms, angles in deg), the
configuration they describe, and a session run from them until a signal, ``--duration``,
the comm timeout or ``--wait-for-pc-s`` without a first correction ends it.
``drake-pathfollow fake-controller`` adds the same options to its own parser."""

import argparse
import math
import signal
import sys
import threading

import numpy as np

from drake_pathfollow.control.joint_vectors import NUM_JOINTS
from drake_pathfollow.egm.fake_controller.config import FakeControllerConfig
from drake_pathfollow.egm.fake_controller.controller import FakeController
from drake_pathfollow.models import ROBOT_NAMES


def _HostPort(text: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise argparse.ArgumentTypeError(f"'{text}' is not HOST:PORT")
    return host, int(port)


def AddFakeControllerArguments(parser: argparse.ArgumentParser) -> None:
    """Adds the fake controller's options to ``parser`` (times in ms, angles in deg)."""
    parser.add_argument("--target", type=_HostPort, default=("127.0.0.1", 6510),
                        metavar="HOST:PORT",
                        help="the PC's EGM address (default 127.0.0.1:6510)")
    parser.add_argument("--bind", type=_HostPort, default=("127.0.0.1", 0),
                        metavar="HOST:PORT",
                        help="the controller's own address (default 127.0.0.1:0)")
    parser.add_argument("--robot", choices=ROBOT_NAMES, default="irb120")
    parser.add_argument("--initial-joints", type=float, nargs=NUM_JOINTS,
                        metavar="DEG", help="start joints, degrees (default: home)")
    parser.add_argument("--period-ms", type=float, default=4.0,
                        help="EGM cycle (the RAPID \\SampleRate), ms; --delay-ms is "
                             "whole cycles of it")
    parser.add_argument("--cycle-ms", type=float, default=None, metavar="MS",
                        help="the cycle the controller really runs at, ms (default: "
                             "--period-ms): 4.032 plays a real IRC5/OmniCore at "
                             "\\SampleRate 4 (ABB's EGM manual), header.tm in whole ms")
    parser.add_argument("--delay-ms", type=float, default=8.0,
                        help="the controller's lag model: pure delay, ms (whole cycles)")
    parser.add_argument("--time-constant-ms", type=float, default=6.0,
                        help="the controller's lag model: time constant, ms")
    parser.add_argument("--comm-timeout-ms", type=float, default=1000.0,
                        help="end the session after this long without a correction, "
                             "counted from the last one, ms")
    parser.add_argument("--wait-for-pc-s", type=float, default=30.0, metavar="S",
                        help="before the first correction, keep sending this long for "
                             "the PC to start answering, s (default 30; inf: for ever)")
    parser.add_argument("--loss", type=float, default=0.0,
                        help="fraction of outgoing datagrams lost")
    parser.add_argument("--duplicate", type=float, default=0.0,
                        help="fraction of outgoing datagrams sent twice")
    parser.add_argument("--reorder", type=float, default=0.0,
                        help="fraction of outgoing datagrams swapped with the next one")
    parser.add_argument("--network-delay-ms", type=float, default=0.0,
                        help="hold each outgoing datagram this long, ms")
    parser.add_argument("--jitter-ms", type=float, default=0.0,
                        help="extra uniform 0..J ms of network delay (can reorder)")
    parser.add_argument("--silence-at", type=float, default=None, metavar="S",
                        help="stop sending S seconds in (still receiving)")
    parser.add_argument("--silence-ms", type=float, default=0.0,
                        help="length of that silence, ms")
    parser.add_argument("--faults-from", "--silence-from", dest="silence_from",
                        choices=("start", "first-correction"), default="start",
                        help="what --silence-at and every other --*-at fault time counts "
                             "from: the session's start (default) or the first correction "
                             "accepted from the PC (--silence-from: the older name)")
    parser.add_argument("--feedback-offset-at", type=float, default=None, metavar="S",
                        help="from S seconds on, report one joint offset (a resolver "
                             "glitch; the arm itself is not moved)")
    parser.add_argument("--feedback-offset-joint", type=int, default=1, metavar="J",
                        help="the joint offset, 1-6 (default 1)")
    parser.add_argument("--feedback-offset-deg", type=float, default=0.0, metavar="D",
                        help="the offset, degrees")
    parser.add_argument("--absurd-feedback-at", type=float, default=None, metavar="S",
                        help="from S seconds on, report one joint as an absurd value")
    parser.add_argument("--absurd-feedback-joint", type=int, default=1, metavar="J",
                        help="the joint reported absurd, 1-6 (default 1)")
    parser.add_argument("--absurd-feedback-deg", type=float, default=1e9, metavar="V",
                        help="the value reported, degrees (default 1e9; nan accepted)")
    parser.add_argument("--second-sender-at", type=float, default=None, metavar="S",
                        help="from S seconds on, also send a copy of each EgmRobot from a "
                             "second port of the same host")
    parser.add_argument("--second-sender-count", type=int, default=None, metavar="N",
                        help="stop the second sender after N datagrams (default: never)")
    parser.add_argument("--second-sender-first", action="store_true",
                        help="the second port sends a copy of the first EgmRobot before "
                             "the controller sends it")
    parser.add_argument("--seqno-jump-at", type=float, default=None, metavar="S",
                        help="at S seconds, one EgmRobot's seqno jumps by --seqno-jump")
    parser.add_argument("--seqno-jump", type=int, default=2**31, metavar="N",
                        help="that jump (mod 2**32; default 2**31)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the network faults")
    parser.add_argument("--motors-off", action="store_true",
                        help="report motorState MOTORS_OFF")
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="run this many seconds (default: until SIGINT/SIGTERM)")
    parser.add_argument("--log-csv", default=None, metavar="FILE",
                        help="write time, q, q_ref, seqno, applied, v_ref, p_WE (s, rad, "
                             "rad/s, m) per cycle to FILE")


def ConfigFromArguments(args) -> FakeControllerConfig:
    """The configuration the parsed options describe, in SI units."""
    return FakeControllerConfig(
        robot=args.robot, target_host=args.target[0], target_port=args.target[1],
        bind_host=args.bind[0], bind_port=args.bind[1],
        initial_positions=(None if args.initial_joints is None
                           else np.deg2rad(args.initial_joints).tolist()),
        period=args.period_ms / 1000.0,
        cycle=None if args.cycle_ms is None else args.cycle_ms / 1000.0,
        delay=args.delay_ms / 1000.0,
        time_constant=args.time_constant_ms / 1000.0,
        comm_timeout=args.comm_timeout_ms / 1000.0, wait_for_pc=args.wait_for_pc_s,
        loss=args.loss,
        duplicate=args.duplicate, reorder=args.reorder,
        network_delay=args.network_delay_ms / 1000.0, jitter=args.jitter_ms / 1000.0,
        silence_at=args.silence_at, silence_duration=args.silence_ms / 1000.0,
        silence_from=args.silence_from.replace("-", "_"),
        feedback_offset_at=args.feedback_offset_at,
        feedback_offset_joint=args.feedback_offset_joint,
        feedback_offset=math.radians(args.feedback_offset_deg),
        absurd_feedback_at=args.absurd_feedback_at,
        absurd_feedback_joint=args.absurd_feedback_joint,
        absurd_feedback=math.radians(args.absurd_feedback_deg),
        second_sender_at=args.second_sender_at,
        second_sender_count=args.second_sender_count,
        second_sender_first=args.second_sender_first,
        seqno_jump_at=args.seqno_jump_at, seqno_jump=args.seqno_jump,
        seed=args.seed, motors_off=args.motors_off, duration=args.duration,
        log_csv=args.log_csv)


def RunFromArguments(args, restore_signal_handlers: bool = True) -> int:
    """Runs a session from parsed options until SIGINT/SIGTERM, ``--duration``, the
    comm timeout or ``--wait-for-pc-s`` without a first correction; prints the summary
    line. 2 for a bad configuration, else 0.

    A program that ends after this passes ``restore_signal_handlers=False``: SIGINT and
    SIGTERM are then ignored once the session is over, so one that arrives as the session
    ends by itself cannot kill the process while it exits (the interpreter resets a Python
    handler, not an ignored signal, to the default as it shuts down)."""
    try:
        config = ConfigFromArguments(args)
        controller = FakeController(config)
    except (ValueError, OSError) as e:
        print(f"fake-controller: error: {e}", file=sys.stderr)
        return 2
    stop = threading.Event()
    previous = {}

    def Stop(signum, frame):
        stop.set()

    for signum in (signal.SIGINT, signal.SIGTERM):
        previous[signum] = signal.signal(signum, Stop)
    try:
        host, port = controller.address
        wait = ("" if math.isinf(config.wait_for_pc)
                else f"up to {config.wait_for_pc:g} s ")
        print(f"fake-controller: {config.robot} sending EGM from {host}:{port} to "
              f"{config.target_host}:{config.target_port} every "
              f"{1000 * config.cycle_time:g} ms; waiting {wait}for the PC's first "
              f"correction", flush=True)
        if controller.second_address is not None:
            print(f"fake-controller: second sender on "
                  f"{controller.second_address[0]}:{controller.second_address[1]}",
                  flush=True)
        summary = controller.run(stop, on_stall=lambda text: print(
            f"fake-controller: warning: {text}", file=sys.stderr, flush=True))
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler if restore_signal_handlers else signal.SIG_IGN)
        controller.close()
    if summary.end_reason == "comm_timeout":
        print(f"fake-controller: no correction for {1000 * config.comm_timeout:g} ms "
              f"(comm timeout): session ended", flush=True)
    elif summary.end_reason == "no_pc":
        print(f"fake-controller: no correction from the PC within "
              f"{config.wait_for_pc:g} s: is drake-pathfollow run listening on "
              f"{config.target_host}:{config.target_port}? session ended", flush=True)
    print(summary.FormatLine(), flush=True)
    return 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        prog="fake-controller",
        description="Plays the ABB controller over EGM: sends EgmRobot, applies "
                    "EgmSensor corrections with the simulated station's lag model.")
    AddFakeControllerArguments(parser)
    # argv None: this process is the program (argparse reads sys.argv).
    return RunFromArguments(parser.parse_args(argv), restore_signal_handlers=argv is not None)
