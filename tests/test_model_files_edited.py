"""Shipped model files edited by hand (a frame renamed, a mesh emptied) are refused naming
the file and what it lacks, not with Drake's RuntimeError and a traceback."""

import re

import pytest


# --- shipped model files edited (a new user's hands) -----------------------------------

@pytest.fixture
def EditedModels(tmp_path, monkeypatch):
    """A copy of the models folder the package reads instead (edit it), and the caches
    of what was read from the real one emptied before and after."""
    import shutil

    from drake_pathfollow import models
    from drake_pathfollow.planning.tool_side_check import WorkpieceMesh

    copy = tmp_path / "models"
    shutil.copytree(models.ModelsDirectory(), copy)
    monkeypatch.setattr(models, "ModelsDirectory", lambda: copy)
    WorkpieceMesh.cache_clear()
    yield copy
    WorkpieceMesh.cache_clear()


@pytest.mark.parametrize("old, new, named", [
    ('<frame name="tcp"', '<frame name="TCP"', "'tcp' (the TCP)"),
    ("sanding_tool", "tool_link", "'sanding_tool' (where the tool is welded")])
def test_a_tool_model_without_its_frames_is_named_not_a_traceback(EditedModels, old, new,
                                                                  named):
    from pydrake.multibody.plant import MultibodyPlant

    from drake_pathfollow.models import AddRobotAndTool, ModelFileBroken

    sdf = EditedModels / "tools" / "sanding_tool.sdf"
    text = sdf.read_text()
    assert old in text
    sdf.write_text(text.replace(old, new))
    with pytest.raises(ModelFileBroken,
                       match=rf"{re.escape(str(sdf))}: .*{re.escape(named)}"):
        AddRobotAndTool(MultibodyPlant(0.0))


@pytest.mark.parametrize("content", ["", "v 0 0 0\nv 1 0 0\n", "\x00garbage\xff" * 300])
def test_a_broken_workpiece_mesh_is_named_not_a_traceback(EditedModels, content):
    from drake_pathfollow.models import ModelFileBroken
    from drake_pathfollow.planning.tool_side_check import WorkpieceMesh

    obj = EditedModels / "workpieces" / "blade.obj"
    obj.write_bytes(content.encode("latin-1"))
    with pytest.raises(ModelFileBroken, match=rf"{re.escape(str(obj))}: the workpiece's mesh cannot be "
                                              "read"):
        WorkpieceMesh("blade")


def test_a_workpiece_mesh_in_millimetres_is_named_as_such(EditedModels):
    # Read as metres, the blade spans ~120 m: the path was refused as running "through
    # the workpiece", its units never named (a new user's hands).
    from drake_pathfollow.models import ModelFileBroken
    from drake_pathfollow.planning.tool_side_check import WorkpieceMesh

    obj = EditedModels / "workpieces" / "blade.obj"
    lines = []
    for line in obj.read_text().splitlines():
        if line.startswith("v "):
            x, y, z = (1000 * float(v) for v in line.split()[1:4])
            line = f"v {x!r} {y!r} {z!r}"
        lines.append(line)
    obj.write_text("\n".join(lines) + "\n")
    with pytest.raises(ModelFileBroken, match=r"spans \d+(\.\d+)? m, more than the 10 m a "
                                              r"cell does: is it in millimetres\? \(in mm"):
        WorkpieceMesh("blade")


@pytest.mark.parametrize("edit, named", [
    ("fixed", "joint 'joint_6' is a weld joint, not revolute"),
    ("no_limits", "joint 'joint_1' has no finite position or velocity limits")])
def test_an_arm_model_edited_out_of_six_limited_joints_is_named(EditedModels, edit, named):
    # A URDF with joint 6 made fixed ran into a Drake assertion in the start pose's
    # solve; one with joint 1's limits removed said "limits.position_lower[0] is not
    # finite (-inf)", no file, no joint (a new user's hands).
    from pydrake.multibody.plant import MultibodyPlant

    from drake_pathfollow.models import AddRobotAndTool, ModelFileBroken

    urdf = EditedModels / "abb_irb120" / "irb120.urdf"
    text = urdf.read_text()
    if edit == "fixed":
        text = text.replace('<joint name="joint_6" type="revolute">',
                            '<joint name="joint_6" type="fixed">')
    else:
        start = text.index('<joint name="joint_1" type="revolute">')
        limit = text.index("<limit ", start)
        end = text.index("/>", limit) + 2
        text = text[:limit] + text[end:]
    urdf.write_text(text)
    with pytest.raises(ModelFileBroken, match=rf"{re.escape(str(urdf))}: {re.escape(named)}"):
        AddRobotAndTool(MultibodyPlant(0.0))
