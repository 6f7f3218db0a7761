"""The scenario: everything a run needs, as dataclasses loaded from YAML.

A scenario file names the robot, the tool, the workpiece and where it sits, the path and
its speed, the controller gains and which station drives the arm. Every field has a
default, so ``{}`` is a valid scenario (the blade raster on the simulated IRB 120).
Loading goes through :func:`LoadScenario`, which refuses unknown keys and bad values with
a message that names them.

SI units throughout (m, rad, s); the EGM boundary alone speaks mm and degrees.

The parts, each importable on its own, all re-exported here:

- :mod:`.config`: the dataclasses, field by field, and where a loaded scenario came from;
- :mod:`.loading`: LoadScenario and ScenarioReplace;
- :mod:`.document_keys`: the raw document's keys and kinds, named by their full key;
- :mod:`.checks`: CheckScenario, every value within the range a run can use;
- :mod:`.loop_checks`: the loop a station closes (watchdog, lag, gains);
- :mod:`.number_checks`: the checks of one value CheckScenario is written with;
- :mod:`.warnings_once`: ScenarioWarning, said once per scenario.
"""

from drake_pathfollow.scenario.checks import (
    MAX_ABORT_TIMEOUT,
    MAX_EGM_PERIOD,
    MAX_MEASUREMENT_NOISE_POSITION,
    MAX_MEASUREMENT_NOISE_ROTATION,
    MAX_MOVE_TCP_SPEED,
    MAX_PATH_SPEED,
    MAX_STALL_DURATION,
    MAX_TIME_MARGIN,
    MIN_EGM_PERIOD,
    MIN_PATH_SPEED,
    MIN_PLANT_TIME_STEP,
    CheckScenario,
)
from drake_pathfollow.scenario.config import (
    CONTROLLER_SCHEMES,
    MAX_PATH_LIFT,
    PUSH_FRAMES,
    SPEED_PLANNERS,
    ControllerConfig,
    DisturbanceConfig,
    EgmStation,
    PathConfig,
    PoseConfig,
    PoseFromConfig,
    PushConfig,
    RobotStationOf,
    Scenario,
    ScenarioError,
    ScenarioErrorPrefix,
    ScenarioFolder,
    ScenarioPointsFile,
    ScenarioSource,
    SetScenarioSource,
    SimEgmStation,
    TravelSettingsOf,
)
from drake_pathfollow.scenario.loading import (
    MAX_SCENARIO_FILE_BYTES,
    LoadScenario,
    ScenarioReplace,
)
from drake_pathfollow.scenario.loop_checks import (
    ABB_DOCUMENTED_LAG,
    MAX_LOOP_PHASE,
    MAX_STATION_LAG,
    MIN_WATCHDOG_CYCLES,
    WARN_LOOP_PHASE,
    WARN_WATCHDOG_CYCLES,
    LoopPhase,
    StationLoopLag,
)
from drake_pathfollow.scenario.warnings_once import (
    ScenarioWarning,
    ScenarioWarningsOnce,
)

__all__ = [
    "ABB_DOCUMENTED_LAG",
    "CONTROLLER_SCHEMES",
    "CheckScenario",
    "ControllerConfig",
    "DisturbanceConfig",
    "EgmStation",
    "LoadScenario",
    "LoopPhase",
    "MAX_ABORT_TIMEOUT",
    "MAX_EGM_PERIOD",
    "MAX_LOOP_PHASE",
    "MAX_MEASUREMENT_NOISE_POSITION",
    "MAX_MEASUREMENT_NOISE_ROTATION",
    "MAX_MOVE_TCP_SPEED",
    "MAX_PATH_LIFT",
    "MAX_PATH_SPEED",
    "MAX_SCENARIO_FILE_BYTES",
    "MAX_STALL_DURATION",
    "MAX_STATION_LAG",
    "MAX_TIME_MARGIN",
    "MIN_EGM_PERIOD",
    "MIN_PATH_SPEED",
    "MIN_PLANT_TIME_STEP",
    "MIN_WATCHDOG_CYCLES",
    "PUSH_FRAMES",
    "PathConfig",
    "PoseConfig",
    "PoseFromConfig",
    "PushConfig",
    "RobotStationOf",
    "SPEED_PLANNERS",
    "Scenario",
    "ScenarioError",
    "ScenarioErrorPrefix",
    "ScenarioFolder",
    "ScenarioPointsFile",
    "ScenarioReplace",
    "ScenarioSource",
    "ScenarioWarning",
    "ScenarioWarningsOnce",
    "SetScenarioSource",
    "SimEgmStation",
    "StationLoopLag",
    "TravelSettingsOf",
    "WARN_LOOP_PHASE",
    "WARN_WATCHDOG_CYCLES",
]
