"""`run` keeps the earlier run's outputs until the robot is ready and the arm is about to
move (new-user QA8: `run helix --connect-timeout 2 --out <a finished run>` with no robot
left one empty log.csv of its 9 files)."""

import pytest

from drake_pathfollow.runs.run_on_robot import RobotNotReady, RunScenario
from drake_pathfollow.scenario import EgmStation, LoadScenario

EARLIER = {"metrics.json": "{}\n", "log.csv": "t,q_0\n0,0\n", "log.npz": "npz",
           "path_3d.png": "png", "notes.txt": "the operator's own file\n"}


def _EarlierRun(folder):
    folder.mkdir()
    for name, text in EARLIER.items():
        (folder / name).write_text(text)


def _Folder(folder):
    return {path.name: path.read_text() for path in folder.iterdir()}


def _OnLoopback(text):
    """The scenario ``text`` on an EGM station over loopback (no robot there)."""
    scenario = LoadScenario(data=text)
    scenario.station = EgmStation(listen_host="127.0.0.1", listen_port=0,
                                  controller_host="127.0.0.1")
    return scenario


def test_no_robot_leaves_the_earlier_outputs_as_they_were(tmp_path):
    scenario = _OnLoopback("path: {source: blade_raster, generator_args: {passes: 1}}")
    out = tmp_path / "run"
    _EarlierRun(out)
    with pytest.raises(RobotNotReady):
        RunScenario(scenario, out_dir=out, connect_timeout=0.3, save_figures=False)
    assert _Folder(out) == EARLIER


def test_a_refused_plan_leaves_the_earlier_outputs_and_makes_no_folder(tmp_path):
    # The path's start 2 m from the robot: refused while the loop is built.
    scenario = _OnLoopback("X_WP: {translation: [2.0, 0.0, 0.1]}")
    out = tmp_path / "run"
    _EarlierRun(out)
    with pytest.raises(Exception, match="out of reach"):
        RunScenario(scenario, out_dir=out, connect_timeout=0.3, save_figures=False)
    assert _Folder(out) == EARLIER
    fresh = tmp_path / "new" / "sub"
    with pytest.raises(Exception, match="out of reach"):
        RunScenario(scenario, out_dir=fresh, connect_timeout=0.3, save_figures=False)
    assert not (tmp_path / "new").exists()
