"""The summary's first line and its steady window (cli.Headline, PrintSummary): a run
that reached the path's end off the path, or whose steady window is only its tail, says
so where the user looks (new-user QA: "done: path completed" for a circle run 26 mm off
the path that never converged, and cross-track figures of the last 8 ms after a push)."""

from drake_pathfollow.cli import Headline, PrintSummary

COMPLETED = {"path_completed": True, "converged_at_s": 2.1, "excursion_max_m": 0.0,
             "converge_threshold_m": 0.5e-3, "duration_s": 10.0,
             "steady_window_s": [2.1, 9.5], "cross_track_rms_m": 1e-5,
             "cross_track_max_m": 2e-5, "overshoot_m": 0.0, "reasons": {}}


def test_a_clean_run_is_completed_and_nothing_more():
    assert Headline(COMPLETED) == "path completed"
    assert Headline({**COMPLETED, "path_completed": False}) == "path NOT completed"


def test_a_completed_run_that_never_stayed_on_the_path_says_so():
    metrics = {**COMPLETED, "converged_at_s": None, "excursion_max_m": None}
    assert Headline(metrics) == ("path completed (its end reached), but the tool never "
                                 "stayed on the path (within 0.5 mm)")


def test_a_completed_run_that_came_onto_the_path_late_says_how_late(capsys):
    # The helix asked at 1 m/s: 252 mm of it all approach, 1.7 mm beside it at the end,
    # "path completed; its tracking was not judged". A quarter of the path is the bar: a
    # start offset converges over the first few per cent at the shipped speeds.
    base = {**COMPLETED, "path_length_m": 0.2521}
    assert Headline({**base, "approach_length_m": 0.06}) == "path completed"
    late = {**base, "approach_length_m": 0.1}
    assert Headline(late) == "path completed, but the tool came onto it only 40% along it"
    PrintSummary(late, [])
    assert ("warning: the tool came onto the path (within 0.5 mm) only 100.0 mm along "
            "it, of its 252.1 mm: the path before was followed beside it"
            in capsys.readouterr().out)
    all_of_it = {**base, "approach_length_m": 0.2521, "converged_at_s": None,
                 "excursions": 0}
    assert Headline(all_of_it) == "path completed, but the tool came onto it only at its end"


def test_a_completed_run_that_left_the_path_says_how_far():
    metrics = {**COMPLETED, "excursions": 3, "excursion_max_m": 35.5e-3}
    assert Headline(metrics) == ("path completed, but the tool left it on the way, up to "
                                 "35.50 mm off")


def test_the_steady_window_is_said_and_a_short_one_warned(capsys):
    PrintSummary(COMPLETED, [])
    out = capsys.readouterr().out.splitlines()
    assert out[1].startswith("  cross-track rms 0.0100 mm, max 0.0200 mm (over 7.40 s)")
    assert not any("steady window is" in line for line in out)
    # 8 ms of a 10 s run (a push at the end): a quarter of the run is the bar.
    PrintSummary({**COMPLETED, "steady_window_s": [9.492, 9.5], "converged_at_s": 9.492},
                 [])
    out = capsys.readouterr().out
    assert ("warning: the steady window is 0.01 s of the 10.00 s run (from t = 9.49 s, "
            "the last time the tool came onto the path)") in out
    # On the path since 2.1 s: the window began where the ramp from rest ended (fourth
    # new-user round: a capped raster's warning blamed an arrival that never happened).
    PrintSummary({**COMPLETED, "steady_window_s": [9.0, 9.5]}, [])
    out = capsys.readouterr().out
    assert "(from t = 9.00 s, the end of the ramp from rest)" in out


def test_a_short_path_says_its_duration_in_ms():
    import numpy as np

    from drake_pathfollow.path import DesiredPath
    from drake_pathfollow.runs.simulate import DescribePath

    x = np.linspace(0.0, 0.002, 5)
    path = DesiredPath.from_points(np.column_stack([0.4 + x, 0 * x, 0 * x + 0.1]), 0.1)
    # 2 mm at 100 mm/s: 20 ms (it said "(0.0 s)").
    assert DescribePath(path).startswith("path: 2.0 mm at 100.0 mm/s (20 ms), ")


def test_a_heading_far_off_its_target_is_warned(capsys):
    PrintSummary({**COMPLETED, "orientation_error_max_rad": 0.03}, [])
    assert "travel direction" not in capsys.readouterr().out
    # The QA's spiral with heading follow: the tool pointed backwards, "path completed".
    PrintSummary({**COMPLETED, "orientation_error_max_rad": 3.14}, [])
    assert ("warning: the tool's travel direction was up to 3.14 rad (180 deg) off its "
            "target, pointing backwards") in capsys.readouterr().out


def test_a_run_whose_tracking_could_not_be_judged_is_not_called_off_the_path():
    # QA8: a path shorter than the speed profile's ramp from rest and stop, the tool
    # 1.4 µm from it all along, was "never stayed on the path": the tool came onto it
    # (excursions counts from there), only the steady window could not be found.
    reason = ("the ramp from rest ran into the ramp-out: the path is shorter than the "
              "speed profile's ramp and stop")
    metrics = {**COMPLETED, "converged_at_s": None, "excursions": 0,
               "excursion_max_m": 0.0, "reasons": {"converged_at_s": reason}}
    assert Headline(metrics) == ("path completed; its tracking was not judged (the ramp "
                                 "from rest ran into the ramp-out)")


def test_failed_ik_ticks_limits_holds_and_speed_spikes_are_said(capsys):
    # New-user audit: a run with a push, noise and a stall printed only "ik alpha min
    # 0.000" over 25 failed IK ticks, 75 held ticks and 436 mm/s at 10 mm/s asked.
    PrintSummary({**COMPLETED, "speed_target_mps": 0.01, "speed_max_overall_mps": 0.0149},
                 [])
    assert "warning: " not in capsys.readouterr().out
    PrintSummary({**COMPLETED, "ik_failed_ticks": 25, "limit_events": 3,
                  "station_hold_ticks": 75, "speed_target_mps": 0.01,
                  "speed_max_overall_mps": 0.436}, [])
    out = capsys.readouterr().out
    assert ("warning: 25 tick(s) whose diff IK failed (the command braked or took the "
            "closest twist: ik_failed_ticks); 3 tick(s) at a joint or speed limit "
            "(limit_events); the station held the arm for 75 tick(s) "
            "(station_hold_ticks); the tool reached 436.0 mm/s, 43.6 times the path "
            "speed (speed_max_overall_mps)") in out


def test_a_joint_driven_past_its_speed_limit_is_counted_and_said(capsys):
    # Third new-user round: a 150 N push (below the bound the push check refuses at)
    # flung joint 5 at 1404 deg/s against its 320 deg/s; nothing said it. The simulated
    # plant caps no speed: the metrics count the measured samples over the model's.
    import math

    import numpy as np

    from drake_pathfollow.analysis.metrics import JointSpeedExcess

    limits = np.full(6, math.radians(320.0))
    v = np.zeros((100, 6))
    v[40:45, 4] = math.radians(1404.0)
    v[42, 3] = -math.radians(358.0)
    excess = JointSpeedExcess(type("Log", (), {"v": v})(), limits)
    assert excess["joint_speed_over_limit_samples"] == 5
    assert excess["joint_speed_over_limit_joint"] == 5
    assert math.degrees(excess["joint_speed_max_rad_s"][3]) == 358.0
    calm = JointSpeedExcess(type("Log", (), {"v": v * 0.1})(), limits)
    assert calm["joint_speed_over_limit_samples"] == 0
    assert calm["joint_speed_over_limit_joint"] is None
    PrintSummary({**COMPLETED, **calm}, [])
    assert "warning: " not in capsys.readouterr().out
    PrintSummary({**COMPLETED, **excess}, [])
    assert ("joint 5 ran at up to 1404 deg/s, 4.4 times its speed limit 320 deg/s, in 5 "
            "sample(s) (joint_speed_over_limit_samples)") in capsys.readouterr().out


def test_joint_speeds_over_a_span_see_through_a_jittery_clock_not_a_real_excess(capsys):
    # An independent robot side: header.tm jittering by 1.5 ms, the readings
    # differentiated over the counted time read joint 4 at 95 deg/s (1.4 times the 70
    # cap) for an arm at 24. The chord over JOINT_SPEED_SPAN is within half of it; an
    # arm really flung over the limit for 0.1 s is still seen, and said as the
    # robot's readings on an EGM run.
    import math

    import numpy as np

    from drake_pathfollow.analysis.metrics import JOINT_SPEED_SPAN, JointSpeedExcess

    rng = np.random.default_rng(3)
    limits = np.full(6, math.radians(70.0))
    k = np.arange(1000)
    t = 4e-3 * k + rng.uniform(-1.5e-3, 1.5e-3, len(k))
    t.sort()
    q = np.zeros((len(k), 6))
    q[:, 3] = math.radians(24.0) * 4.032e-3 * k  # the arm's true motion
    v = np.vstack([np.zeros((1, 6)), np.diff(q, axis=0) / np.diff(t)[:, None]])
    log = type("Log", (), {"t": t, "q": q, "v": v})()
    assert JointSpeedExcess(log, limits)["joint_speed_over_limit_samples"] > 0
    seen = JointSpeedExcess(log, limits, span=JOINT_SPEED_SPAN)
    assert seen["joint_speed_over_limit_samples"] == 0
    assert math.degrees(seen["joint_speed_max_rad_s"][3]) < 24.0 * 1.5
    # Flung at 150 deg/s for 0.1 s (25 samples) in the middle: seen over the span.
    q[500:, 4] = np.minimum(4.032e-3 * (k[500:] - 500), 0.1) * math.radians(150.0)
    flung = JointSpeedExcess(type("Log", (), {"t": t, "q": q, "v": v})(), limits,
                             span=JOINT_SPEED_SPAN)
    assert flung["joint_speed_over_limit_joint"] == 5
    assert flung["joint_speed_over_limit_samples"] >= 20
    from drake_pathfollow.cli import _TroubleCounts

    said = " ".join(_TroubleCounts({**COMPLETED, **flung, "egm_ticks": 1000}))
    assert "the robot's readings moved faster" in said and "simulated" not in said
