"""A path at the edge of the arm's reach is refused naming the stretched arm (travel QA8:
an arc 0.58 m out round the IRB 120's base, its wrist centre 0.1 µm past what the arm
reaches, was refused as "a spline through points closer than their precision")."""

import numpy as np
import pytest

from drake_pathfollow.path import SavePoints
from drake_pathfollow.planning.plan_run import PlanRun
from drake_pathfollow.planning.start_pose import UnreachableError
from drake_pathfollow.scenario import LoadScenario


def test_an_arc_at_the_edge_of_the_reach_names_the_stretched_arm(tmp_path):
    radius = 0.58
    theta = np.linspace(-0.05, 0.05, 101) / radius * 1.0
    points = np.column_stack([radius * np.cos(theta), radius * np.sin(theta),
                              np.full(len(theta), 0.10)])
    normals = np.tile([0.0, 0.0, 1.0], (len(theta), 1))
    SavePoints(tmp_path / "arc.csv", points, normals)
    scenario = LoadScenario(data=f"""
workpiece: none
path: {{source: file, file: {tmp_path / 'arc.csv'}, speed: 0.01}}
start_offset: [0.0, 0.0, 0.0]
""")
    with pytest.raises(UnreachableError, match=r"the arm stretched to its reach there "
                                               r"\(the wrist centre 58\d\.\d\d mm from the "
                                               r"shoulder, at most 58\d\.\d\d\): move the "
                                               r"workpiece closer to the robot"):
        PlanRun(scenario)
