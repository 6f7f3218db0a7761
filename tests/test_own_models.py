"""A scenario may name the user's own tool and workpiece as SDFormat files (absolute, or
relative to the scenario file), not only the shipped ones (a new user's hands: "tool
'my_tool.sdf' is not one of sanding_tool", and the README said nothing of how to add
one)."""

import shutil

import numpy as np
import pytest

from drake_pathfollow.models import (
    ModelFileBroken, ModelsDirectory, ROBOT_FLANGE_FRAME, MakeRobotPlant, TcpFrame)
from drake_pathfollow.scenario import LoadScenario, ScenarioError

# The shipped tool with its link renamed and its TCP 0.2 m out instead of 0.115.
TCP_LENGTH = 0.2


def _OwnTool(folder):
    text = (ModelsDirectory() / "tools" / "sanding_tool.sdf").read_text()
    text = text.replace("sanding_tool", "my_spindle").replace("0 0 0.115 0 0 0",
                                                             f"0 0 {TCP_LENGTH} 0 0 0")
    assert f"0 0 {TCP_LENGTH} 0 0 0" in text
    (folder / "my_spindle.sdf").write_text(text)


def _OwnWorkpiece(folder):
    (folder / "part").mkdir()
    shutil.copy(ModelsDirectory() / "workpieces" / "blade.obj", folder / "part" / "part.obj")
    text = (ModelsDirectory() / "workpieces" / "blade.sdf").read_text()
    text = text.replace("package://drake_pathfollow/workpieces/blade.obj", "part.obj")
    text = text.replace('<link name="workpiece">', '<link name="part_frame">')
    (folder / "part" / "part.sdf").write_text(text)


SCENARIO = """
tool: my_spindle.sdf
workpiece: part/part.sdf
X_WP: {translation: [0.35, -0.06, 0.10]}
path: {source: blade_raster, generator_args: {passes: 1}, speed: 0.02}
start_offset: [0.0, -0.010, 0.0]
"""


def test_an_own_tool_is_welded_at_its_first_link_and_its_tcp_is_used(tmp_path):
    _OwnTool(tmp_path)
    plant = MakeRobotPlant("irb120", str(tmp_path / "my_spindle.sdf"))
    context = plant.CreateDefaultContext()
    X_flange_tcp = plant.CalcRelativeTransform(
        context, plant.GetFrameByName(ROBOT_FLANGE_FRAME), TcpFrame(plant))
    np.testing.assert_allclose(X_flange_tcp.translation(), [0, 0, TCP_LENGTH], atol=1e-12)


def test_a_scenario_runs_with_its_own_tool_and_workpiece_named_relative_to_it(
        tmp_path, monkeypatch):
    from drake_pathfollow.runs.simulate import SimulateScenario

    _OwnTool(tmp_path)
    _OwnWorkpiece(tmp_path)
    (tmp_path / "job.yaml").write_text(SCENARIO)
    monkeypatch.chdir(tmp_path.parent)
    scenario = LoadScenario(filename=tmp_path / "job.yaml")
    assert scenario.tool == str(tmp_path / "my_spindle.sdf")
    assert scenario.workpiece == str(tmp_path / "part" / "part.sdf")
    result = SimulateScenario(scenario, save_figures=False)
    assert result.metrics["path_completed"], result.metrics.get("error")
    # The own workpiece is the blade again: with the shipped tool, the run is the shipped
    # blade's, to the last digit (the workpiece only checks the sides and is drawn).
    own_part = LoadScenario(filename=tmp_path / "job.yaml")
    own_part.tool = "sanding_tool"
    shipped = LoadScenario(filename=tmp_path / "job.yaml")
    shipped.tool, shipped.workpiece = "sanding_tool", "blade"
    a = SimulateScenario(own_part, save_figures=False).metrics
    b = SimulateScenario(shipped, save_figures=False).metrics
    assert a["path_completed"] and a["cross_track_rms_m"] == b["cross_track_rms_m"]


def test_a_start_inside_an_own_workpiece_is_refused_as_with_a_shipped_one(tmp_path):
    from drake_pathfollow.planning.plan_run import PlanRun

    _OwnWorkpiece(tmp_path)
    (tmp_path / "job.yaml").write_text(
        SCENARIO.replace("tool: my_spindle.sdf\n", "").replace(
            "start_offset: [0.0, -0.010, 0.0]", "start_offset: [0.0, 0.0, -0.010]"))
    with pytest.raises(ScenarioError, match="the tool starts inside the workpiece .*part.sdf"):
        PlanRun(LoadScenario(filename=tmp_path / "job.yaml"))


def test_own_model_files_that_cannot_be_used_are_named(tmp_path):
    from drake_pathfollow.models import AddRobotAndTool, CheckModelFiles
    from pydrake.multibody.plant import MultibodyPlant

    with pytest.raises(ValueError, match=r"tool .*nothere\.sdf: no such file"):
        CheckModelFiles("irb120", str(tmp_path / "nothere.sdf"))
    _OwnTool(tmp_path)
    text = (tmp_path / "my_spindle.sdf").read_text().replace('<frame name="tcp"',
                                                             '<frame name="nib"')
    (tmp_path / "no_tcp.sdf").write_text(text)
    with pytest.raises(ModelFileBroken, match=r"no_tcp\.sdf: no frame or link named 'tcp' "
                                              r"\(the TCP\); add it"):
        AddRobotAndTool(MultibodyPlant(0.0), "irb120", str(tmp_path / "no_tcp.sdf"))
    with pytest.raises(ScenarioError, match="nor a path to your own tool's .sdf file"):
        LoadScenario(data="tool: my_spindle.stl\n")
