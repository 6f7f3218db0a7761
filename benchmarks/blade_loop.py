"""The closed loop the loop benchmarks time: the blade scenario from 10 mm beside the
path, built and initialised (bench_loop, loop_stages, loop_floor)."""

from pydrake.systems.analysis import Simulator

from drake_pathfollow.diagram import BuildPathFollowingDiagram
from drake_pathfollow.models import ModelsDirectory
from drake_pathfollow.scenario import LoadScenario


def StartBladeLoop(kinematic: bool = False):
    """(PathFollowingDiagram, Simulator) of the blade scenario, initialised at t = 0 (its
    station dynamic or kinematic). Callers that patch the product's classes must do so
    before this builds: the systems bind their callbacks then."""
    scenario = LoadScenario(filename=ModelsDirectory() / "scenarios" / "blade_sanding.yaml")
    scenario.station.kinematic = kinematic
    built = BuildPathFollowingDiagram(scenario, check_reachable=False)
    simulator = Simulator(built.diagram)
    built.SetInitialConditions(simulator.get_mutable_context())
    simulator.Initialize()
    return built, simulator
