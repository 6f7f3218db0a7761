"""Where the robot, tool and workpiece models live and how to add them to a plant.

Every model resolves as ``package://drake_pathfollow/<folder>/<file>`` once
``AddDrakePathfollowPackage(parser)`` has registered ``models/package.xml``
(``ModelsDirectory()`` says where that folder is, in a checkout or installed).

Frames: the robot's ``base_link`` is welded to the world W, the tool's ``sanding_tool``
frame to the robot's ``tool0`` (flange, z out of the flange), and the tool's ``tcp``
frame is the controller's TCP frame E.
"""

import dataclasses
import math
import pathlib

import numpy as np
from pydrake.math import RigidTransform
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import Frame, ModelInstanceIndex

PACKAGE_NAME = "drake_pathfollow"

ROBOT_MODELS = {
    "irb120": "package://drake_pathfollow/abb_irb120/irb120.urdf",
    "irb1200": "package://drake_pathfollow/abb_irb1200/irb1200.urdf",
}

# The robots a scenario may name.
ROBOT_NAMES = tuple(ROBOT_MODELS)

TOOL_MODELS = {
    "sanding_tool": "package://drake_pathfollow/tools/sanding_tool.sdf",
}

WORKPIECE_MODELS = {
    "blade": "package://drake_pathfollow/workpieces/blade.sdf",
    "gear": "package://drake_pathfollow/workpieces/gear.sdf",
}

# Names shared by every robot model (the ROS-Industrial layout).
ROBOT_BASE_FRAME = "base_link"
ROBOT_FLANGE_FRAME = "tool0"
ROBOT_JOINT_NAMES = tuple(f"joint_{i}" for i in range(1, 7))
# Frame of each tool model that is welded to tool0, and its TCP frame E.
TOOL_MOUNT_FRAME = {"sanding_tool": "sanding_tool"}
TCP_FRAME_NAME = "tcp"
# A scenario's tool or workpiece is a shipped model's name, or a path to the user's own
# SDFormat file (OwnModelFile): a tool whose first link is the face welded to tool0 and
# that has a frame named TCP_FRAME_NAME; a workpiece whose first link is the frame P,
# with a collision mesh.
OWN_MODEL_SUFFIX = ".sdf"

# Start configurations away from the wrist singularity (J5 = 0 aligns J4 and J6).
_HOME_POSITIONS_DEG = {
    "irb120": (0.0, 0.0, 0.0, 0.0, 30.0, 0.0),
    "irb1200": (0.0, 0.0, 0.0, 0.0, 30.0, 0.0),
}


def ModelsDirectory() -> pathlib.Path:
    """The folder holding ``package.xml`` and every model file (scenarios included).

    In a checkout, and an editable install (which runs from one), it is the repository's
    top-level ``models/``; a wheel carries the same files inside the package as
    ``drake_pathfollow/_models`` (pyproject.toml maps one onto the other).

    Raises:
        FileNotFoundError: the folder, or its ``package.xml``, is missing.
    """
    package_dir = pathlib.Path(__file__).resolve().parent
    # The checkout is told by its pyproject.toml beside the package, not by a models/
    # there: site-packages may hold another distribution's top-level "models".
    if (package_dir.parent / "pyproject.toml").is_file():
        directory = package_dir.parent / "models"
    else:
        directory = package_dir / "_models"
    if not (directory / "package.xml").is_file():
        raise FileNotFoundError(
            f"drake_pathfollow: models folder not found at {directory}; reinstall")
    return directory


def _ShippedFile(folder: str, name: str) -> pathlib.Path | None:
    """The YAML file called ``name`` (with or without .yaml) in the models' ``folder``,
    or None: a name with a folder in it is a path, never a shipped file's name."""
    if not name or "/" in name or "\\" in name:
        return None
    directory = ModelsDirectory() / folder
    for candidate in (directory / name, directory / f"{name}.yaml"):
        if candidate.is_file():
            return candidate
    return None


def _ShippedNames(folder: str) -> list[str]:
    return sorted(path.stem for path in (ModelsDirectory() / folder).glob("*.yaml"))


def ShippedScenarioFile(name: str) -> pathlib.Path | None:
    """The shipped scenario called ``name`` (``helix`` or ``helix.yaml``), or None."""
    return _ShippedFile("scenarios", name)


def ShippedScenarioNames() -> list[str]:
    """The names of the shipped scenarios (models/scenarios/*.yaml), sorted."""
    return _ShippedNames("scenarios")


def ShippedStudyFile(name: str) -> pathlib.Path | None:
    """The shipped study spec called ``name`` (models/studies: ``sweep_example``), or
    None: an installed wheel has no benchmarks/ folder, and the README's example spec
    must run from it."""
    return _ShippedFile("studies", name)


def ShippedStudyNames() -> list[str]:
    """The names of the shipped study specs (models/studies/*.yaml), sorted."""
    return _ShippedNames("studies")


def AddDrakePathfollowPackage(parser: Parser) -> None:
    """Registers ``models/package.xml`` with the parser's package map.

    Calling it again on the same parser is harmless.
    """
    package_map = parser.package_map()
    package_xml = ModelsDirectory() / "package.xml"
    if package_map.Contains(PACKAGE_NAME):
        # AddPackageXml refuses a second, different path for the same name; the same
        # path is fine but is checked here so the error names this package.
        registered = pathlib.Path(package_map.GetPath(PACKAGE_NAME)).resolve()
        if registered != package_xml.parent:
            raise ValueError(
                f"package '{PACKAGE_NAME}' is already registered at {registered}, "
                f"not at {package_xml.parent}")
        return
    package_map.AddPackageXml(str(package_xml))


class ModelFileMissing(ValueError):
    """A model file the package ships (a robot, tool or workpiece, or a mesh one of them
    names) is not in ModelsDirectory(): the installation is incomplete. A ValueError, as
    every input the command line cannot run with (exit 2)."""


class ModelFileBroken(ValueError):
    """A model file the package ships is there but unusable (edited: a frame renamed, a
    mesh emptied): said naming the file and what it lacks, exit 2, not Drake's
    RuntimeError and a traceback (a new user's hands)."""


def ModelFile(url: str) -> pathlib.Path:
    """The file of a shipped model's ``package://drake_pathfollow/...`` URL.

    Raises:
        ModelFileMissing: it is not there. Drake's parser would raise a RuntimeError
            ("URI '...' resolved to '...' which does not exist") deep in a run's build,
            a traceback that reads as a bug rather than a broken installation.
    """
    prefix = f"package://{PACKAGE_NAME}/"
    if not url.startswith(prefix):
        raise ValueError(f"{url}: not a URL of the {PACKAGE_NAME} package ({prefix}...)")
    path = ModelsDirectory() / url[len(prefix):]
    if not path.is_file():
        raise _Missing(path, url)
    return path


def _Missing(path: pathlib.Path, what: str) -> ModelFileMissing:
    return ModelFileMissing(
        f"{path}: model file missing ({what}): the {PACKAGE_NAME} installation is "
        "incomplete; restore the file, or reinstall (pip install .)")


def _CheckModelAndNamedFiles(url: str) -> None:
    """ModelFileMissing for the shipped model ``url`` or any mesh or other file it names
    (a URDF's ``filename``, an SDF's ``<uri>``: package URLs and relative paths) that is
    not there."""
    model = ModelFile(url)
    missing = _MissingNamedFile(model)
    if missing is not None:
        raise _Missing(missing, f"named by {url}")


def _MissingNamedFile(model: pathlib.Path) -> pathlib.Path | None:
    """The first file beside ``model`` that it names and that is not there, None if
    none is; a package URL it names that is missing raises (ModelFile)."""
    for named in _NamedFiles(model):
        if named.startswith("package://"):
            ModelFile(named)
        elif "://" not in named and not (model.parent / named).is_file():
            return model.parent / named
    return None


def CheckModelFiles(robot: str, tool: str, workpiece: str = "none") -> None:
    """Raises ModelFileMissing naming the first file the robot, tool and workpiece
    ("none": no model) need that is missing: each model file, and every mesh or other
    file it names."""
    urls = [ROBOT_MODELS[robot]]
    for kind, name, known in (("tool", tool, TOOL_MODELS),
                              ("workpiece", workpiece, WORKPIECE_MODELS)):
        if IsOwnModel(name):
            _CheckOwnModelFiles(kind, pathlib.Path(name).expanduser())
        elif name in known:
            urls.append(known[name])
    for url in urls:
        _CheckModelAndNamedFiles(url)


def _NamedFiles(model: pathlib.Path) -> list[str]:
    """The files a URDF or SDF model names (meshes), as written in it."""
    from xml.etree import ElementTree

    root = ElementTree.parse(model).getroot()
    named = [element.get("filename") for element in root.iter() if element.get("filename")]
    named += [element.text.strip() for element in root.iter("uri")
              if element.text and element.text.strip()]
    return named


def AddModelFile(parser: Parser, url: str) -> list[ModelInstanceIndex]:
    """``parser.AddModels(url=url)`` of a shipped model, its files checked first
    (CheckModelFiles' ModelFileMissing, not Drake's RuntimeError)."""
    _CheckModelAndNamedFiles(url)
    return parser.AddModels(url=url)


def _CheckName(kind: str, name: str, known: dict) -> None:
    if name not in known and not (kind in ("tool", "workpiece") and IsOwnModel(name)):
        raise ValueError(f"{kind} '{name}' is not one of {tuple(known)}, nor a path to "
                         f"an {OWN_MODEL_SUFFIX} file")


def IsOwnModel(name: str) -> bool:
    """Whether a scenario's tool or workpiece ``name`` is a path to the user's own
    SDFormat file rather than a shipped model's name."""
    return str(name).lower().endswith(OWN_MODEL_SUFFIX)


def ToolModelFile(tool: str) -> pathlib.Path:
    """The SDFormat file of a tool: a shipped one's (TOOL_MODELS), or the user's own."""
    if IsOwnModel(tool):
        return pathlib.Path(tool).expanduser()
    _CheckName("tool", tool, TOOL_MODELS)
    return ModelFile(TOOL_MODELS[tool])


def WorkpieceModelFile(workpiece: str) -> pathlib.Path:
    """The SDFormat file of a workpiece: a shipped one's (WORKPIECE_MODELS), or the
    user's own."""
    if IsOwnModel(workpiece):
        return pathlib.Path(workpiece).expanduser()
    _CheckName("workpiece", workpiece, WORKPIECE_MODELS)
    return ModelFile(WORKPIECE_MODELS[workpiece])


def FirstLinkName(sdf_file: pathlib.Path) -> str:
    """The name of the first link of the model in ``sdf_file`` (an own tool's mounting
    face, an own workpiece's frame P); ModelFileBroken when it has none."""
    from xml.etree import ElementTree

    try:
        link = ElementTree.parse(sdf_file).getroot().find(".//model/link")
    except ElementTree.ParseError as e:
        raise ModelFileBroken(f"{sdf_file}: not an SDFormat (XML) file: {e}") from None
    if link is None or not link.get("name"):
        raise ModelFileBroken(f"{sdf_file}: no <model> with a <link> in it")
    return link.get("name")


def ToolMountFrame(tool: str) -> str:
    """The frame of a tool's model welded to the robot's flange (tool0)."""
    return FirstLinkName(ToolModelFile(tool)) if IsOwnModel(tool) else TOOL_MOUNT_FRAME[tool]


def AddModelOf(parser: Parser, kind: str, name: str) -> list[ModelInstanceIndex]:
    """Parses the shipped model ``name`` (AddModelFile's checks), or the user's own
    SDFormat file, into ``parser``'s plant; Drake's refusal of a file it cannot read is
    ModelFileBroken naming the file."""
    if not IsOwnModel(name):
        known = {"robot": ROBOT_MODELS, "tool": TOOL_MODELS,
                 "workpiece": WORKPIECE_MODELS}[kind]
        _CheckName(kind, name, known)
        return _AddModel(parser, known[name])
    model = pathlib.Path(name).expanduser()
    _CheckOwnModelFiles(kind, model)
    try:
        return parser.AddModels(file_name=str(model))
    except RuntimeError as e:
        raise ModelFileBroken(f"{model}: Drake cannot read this model: "
                              f"{str(e).strip().splitlines()[0][:300]}") from None


def _CheckOwnModelFiles(kind: str, model: pathlib.Path) -> None:
    """ValueError naming a user's own model file that is missing, or a file it names
    beside it (a mesh) that is."""
    if not model.is_file():
        raise ValueError(f"{kind} {model}: no such file (an own {kind} is an SDFormat "
                         "file: its path absolute, or relative to the scenario file)")
    missing = _MissingNamedFile(model)
    if missing is not None:
        raise ValueError(f"{missing}: no such file (named by the {kind} model {model})")


def AddRobotAndTool(
    plant: MultibodyPlant, robot: str = "irb120", tool: str = "sanding_tool"
) -> tuple[ModelInstanceIndex, ModelInstanceIndex]:
    """Parses robot and tool into ``plant``, welds base_link to the world and the tool to
    tool0. Returns (robot_instance, tool_instance). The plant must not be finalized.

    A plant holds one robot and one tool from here: their model instance names are the
    model names of the files (e.g. ``abb_irb120``, ``sanding_tool``).
    """
    _CheckName("robot", robot, ROBOT_MODELS)
    _CheckName("tool", tool, TOOL_MODELS)
    if plant.is_finalized():
        raise ValueError("AddRobotAndTool needs a plant that is not finalized yet")
    parser = Parser(plant)
    AddDrakePathfollowPackage(parser)
    (robot_instance,) = _AddModel(parser, ROBOT_MODELS[robot])
    tool_instances = AddModelOf(parser, "tool", tool)
    tool_file = ToolModelFile(tool)
    if len(tool_instances) != 1:
        raise ModelFileBroken(f"{tool_file}: {len(tool_instances)} models in it; a "
                              "tool's file holds one")
    (tool_instance,) = tool_instances
    robot_file = ModelFile(ROBOT_MODELS[robot])
    _CheckArmJoints(plant, robot_instance, robot_file)
    mount = ToolMountFrame(tool)
    fix = ("add it" if IsOwnModel(tool) else
           "the file was edited? restore it, or reinstall drake_pathfollow")
    for model, instance, frame, role in (
            (robot_file, robot_instance, ROBOT_BASE_FRAME, "the base welded to the world"),
            (robot_file, robot_instance, ROBOT_FLANGE_FRAME, "the flange the tool is "
             "welded to"),
            (tool_file, tool_instance, mount, "where the tool is welded to the flange"),
            (tool_file, tool_instance, TCP_FRAME_NAME, "the TCP")):
        if not plant.HasFrameNamed(frame, instance):
            raise ModelFileBroken(
                f"{model}: no frame or link named '{frame}' ({role}); {fix}")
    plant.WeldFrames(
        plant.world_frame(),
        plant.GetFrameByName(ROBOT_BASE_FRAME, robot_instance),
        RigidTransform())
    plant.WeldFrames(
        plant.GetFrameByName(ROBOT_FLANGE_FRAME, robot_instance),
        plant.GetFrameByName(mount, tool_instance),
        RigidTransform())
    return robot_instance, tool_instance


def _CheckArmJoints(plant: MultibodyPlant, instance: ModelInstanceIndex, model) -> None:
    """ModelFileBroken naming ``model`` (its file) and the joint when one of the arm's
    ROBOT_JOINT_NAMES is missing, not revolute (made fixed) or without finite position
    and velocity limits: a URDF edited so ran into a Drake assertion deep in the start
    pose's solve, or "limits.position_lower[0] is not finite" (a new user's hands)."""
    for number, name in enumerate(ROBOT_JOINT_NAMES, start=1):
        if not plant.HasJointNamed(name, instance):
            raise ModelFileBroken(f"{model}: no joint named '{name}' (joint {number} of "
                                  "the arm's six)")
        joint = plant.GetJointByName(name, instance)
        if joint.num_positions() != 1 or joint.type_name() != "revolute":
            raise ModelFileBroken(f"{model}: joint '{name}' is a {joint.type_name()} joint, not "
                                  "revolute: the arm here has six revolute joints")
        limits = (joint.position_lower_limits()[0], joint.position_upper_limits()[0],
                  joint.velocity_upper_limits()[0])
        if not all(math.isfinite(x) for x in limits):
            raise ModelFileBroken(
                f"{model}: joint '{name}' has no finite position or velocity limits "
                f"(<limit lower upper velocity>: {', '.join(f'{x:g}' for x in limits)}): "
                "the run plans within them")


def _AddModel(parser: Parser, url: str) -> list[ModelInstanceIndex]:
    """AddModelFile, with Drake's refusal of a file it cannot parse said as
    ModelFileBroken naming the file."""
    try:
        return AddModelFile(parser, url)
    except RuntimeError as e:
        raise ModelFileBroken(f"{ModelFile(url)}: Drake cannot read this model: "
                              f"{str(e).strip().splitlines()[0][:300]}") from None


def TcpFrame(plant: MultibodyPlant, tool_instance: ModelInstanceIndex | None = None) -> Frame:
    """The TCP frame E (the tool's ``tcp`` frame). Without ``tool_instance`` the plant
    must hold exactly one frame named ``tcp``."""
    if tool_instance is not None:
        return plant.GetFrameByName(TCP_FRAME_NAME, tool_instance)
    if not plant.HasFrameNamed(TCP_FRAME_NAME):
        raise ValueError(f"the plant has no frame named '{TCP_FRAME_NAME}'; add a tool first")
    # Drake itself refuses (RuntimeError) when several model instances have one.
    return plant.GetFrameByName(TCP_FRAME_NAME)


@dataclasses.dataclass(frozen=True)
class RobotLimits:
    """Joint limits of one robot, in joint order joint_1..joint_6, SI units.

    velocity and acceleration are symmetric magnitudes: |q̇_i| ≤ velocity[i],
    |q̈_i| ≤ acceleration[i].
    """

    # Joint position limits, rad.
    position_lower: np.ndarray
    position_upper: np.ndarray
    # Maximum joint speed, rad/s (the URDF `velocity`, ABB's maximum axis speed).
    velocity: np.ndarray
    # Maximum joint acceleration, rad/s² (the URDF `drake:acceleration`).
    acceleration: np.ndarray


def GetRobotLimits(plant: MultibodyPlant, robot_instance: ModelInstanceIndex) -> RobotLimits:
    """Reads the robot's joint limits from a finalized plant (the parsed model is the
    single source of the numbers)."""
    if not plant.is_finalized():
        raise ValueError("GetRobotLimits needs a finalized plant")

    def Positions(values):
        return np.array(plant.GetPositionsFromArray(robot_instance, values), dtype=float)

    def Velocities(values):
        return np.array(plant.GetVelocitiesFromArray(robot_instance, values), dtype=float)

    velocity_lower = Velocities(plant.GetVelocityLowerLimits())
    velocity_upper = Velocities(plant.GetVelocityUpperLimits())
    acceleration_lower = Velocities(plant.GetAccelerationLowerLimits())
    acceleration_upper = Velocities(plant.GetAccelerationUpperLimits())
    for name, lower, upper in (("velocity", velocity_lower, velocity_upper),
                               ("acceleration", acceleration_lower, acceleration_upper)):
        if not np.array_equal(-lower, upper):
            index = int(np.flatnonzero(-lower != upper)[0])
            raise ValueError(f"{name} limits of joint index {index} are not symmetric")
        if not np.all(np.isfinite(upper)):
            index = int(np.flatnonzero(~np.isfinite(upper))[0])
            raise ValueError(f"{name} limit of joint index {index} is not set in the model")
    limits = RobotLimits(
        position_lower=Positions(plant.GetPositionLowerLimits()),
        position_upper=Positions(plant.GetPositionUpperLimits()),
        velocity=velocity_upper,
        acceleration=acceleration_upper)
    for field in dataclasses.fields(limits):
        getattr(limits, field.name).setflags(write=False)
    return limits


def ArmLimits(plant: MultibodyPlant) -> RobotLimits:
    """The joint limits of the arm in a finalized plant (the model instance that owns the
    joints; a tool has none)."""
    return GetRobotLimits(plant, plant.GetJointByName(ROBOT_JOINT_NAMES[0]).model_instance())


def CapJointSpeeds(limits: RobotLimits, cap: float) -> RobotLimits:
    """``limits`` with every joint speed at most ``cap`` (rad/s); the same object when
    no speed is above it."""
    if np.all(limits.velocity <= cap):
        return limits
    velocity = np.minimum(limits.velocity, cap)
    velocity.setflags(write=False)
    return dataclasses.replace(limits, velocity=velocity)


def HomePositions(robot: str) -> np.ndarray:
    """A start configuration (rad) with the tool pointing down-forward and the wrist away
    from its J5 = 0 singularity."""
    _CheckName("robot", robot, _HOME_POSITIONS_DEG)
    return np.deg2rad(np.array(_HOME_POSITIONS_DEG[robot]))


def MakeRobotPlant(
    robot: str = "irb120", tool: str = "sanding_tool", time_step: float = 0.0
) -> MultibodyPlant:
    """A finalized plant holding only robot and tool: the controller's model for
    differential IK (no workpiece, no SceneGraph)."""
    plant = MultibodyPlant(time_step)
    AddRobotAndTool(plant, robot, tool)
    plant.Finalize()
    return plant
