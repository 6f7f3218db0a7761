"""A wheel of drake_pathfollow works on its own (issue #12): built from the sources as
``pip install .`` builds it, installed into a folder of its own and run from outside the
checkout, it finds the models it carries (a wheel without ``models/`` failed in Drake's
parser on ``models/package.xml``).

The wheel is built with build isolation, as a user's ``pip install .`` builds it: pip
fetches the build backend pyproject.toml asks for (setuptools>=77; the project's venv may
hold an older one, which cannot read the SPDX ``license``). That costs about 4 s more than
``--no-build-isolation`` (5-6.5 s against 1.5-3 s measured on two busy cores). The build
runs on a copy of the sources, since setuptools writes ``build/`` and ``*.egg-info`` into
the tree it builds.
"""

import json
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

REPOSITORY = Path(__file__).resolve().parents[1]

# Folders at the top of a checkout that are not sources (or are a build's leftovers).
_NOT_SOURCES = {".git", ".venv", "out", "build", "dist", ".pytest_cache", ".ruff_cache"}

# One raster pass over the blade (the default workpiece) on the kinematic station: the
# robot, tool and workpiece models are all parsed, and the run takes seconds.
SCENARIO = """
path: {source: blade_raster, generator_args: {passes: 1}, speed: 0.02}
station: !SimEgmStation {kinematic: true}
"""

# Where the installed package says its models are, from every place that names them.
_PROBE = """
import json
import drake_pathfollow
from drake_pathfollow.models import ModelsDirectory
from drake_pathfollow.runs.comparison import SCENARIOS
from drake_pathfollow.runs.notebook_support import ScenarioFile
from drake_pathfollow.workpieces import MODELS_DIRECTORY
print(json.dumps({
    "package": drake_pathfollow.__file__,
    "models": str(ModelsDirectory()),
    "package_xml": str(ModelsDirectory() / "package.xml"),
    "comparison_scenarios": str(SCENARIOS),
    "notebook_scenario": str(ScenarioFile("blade_sanding")),
    "workpieces": str(MODELS_DIRECTORY),
}))
"""


def _Run(command, *, cwd, env=None, timeout=120):
    result = subprocess.run([str(c) for c in command], cwd=cwd, env=env,
                            capture_output=True, text=True, timeout=timeout)
    assert result.returncode == 0, (
        f"{' '.join(map(str, command))} exited {result.returncode}\n"
        f"stdout: {result.stdout[-3000:]}\nstderr: {result.stderr[-3000:]}")
    return result


def _IgnoreNonSources(directory, names):
    ignored = {n for n in names if n == "__pycache__" or n.endswith(".egg-info")}
    if Path(directory) == REPOSITORY:
        ignored |= _NOT_SOURCES & set(names)
    return ignored


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """(the copy of the sources built, the wheel file, the folder it is installed in, a
    folder outside the checkout)."""
    root = tmp_path_factory.mktemp("wheel")
    source = root / "source"
    shutil.copytree(REPOSITORY, source, ignore=_IgnoreNonSources)
    _Run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--wheel-dir", root / "dist",
          source], cwd=root)
    (wheel,) = (root / "dist").glob("drake_pathfollow-*.whl")
    site = root / "site"
    _Run([sys.executable, "-m", "pip", "install", "--no-deps", "--target", site, wheel],
         cwd=root)
    return source, wheel, site, root


def _InstalledEnvironment(site: Path) -> dict:
    # PYTHONPATH is only the installed folder: the checkout's editable install must not
    # be what is imported (asserted where it matters).
    env = dict(os.environ, PYTHONPATH=str(site))
    env.pop("PYTHONHOME", None)
    return env


def test_the_wheel_holds_every_module_and_every_model(installed):
    # Against the copy built, not the checkout, which others may be editing meanwhile.
    source, wheel, _, _ = installed
    names = set(zipfile.ZipFile(wheel).namelist())
    package = source / "drake_pathfollow"
    modules = {f"drake_pathfollow/{p.relative_to(package).as_posix()}"
               for p in package.rglob("*")
               if p.is_file() and "__pycache__" not in p.parts and p.suffix != ".pyc"}
    assert not modules - names, f"files of the package missing from the wheel (a " \
        f"subpackage not in pyproject.toml's [tool.setuptools] packages?): " \
        f"{sorted(modules - names)}"
    models = source / "models"
    model_files = {f"drake_pathfollow/_models/{p.relative_to(models).as_posix()}"
                   for p in models.rglob("*") if p.is_file()}
    assert "drake_pathfollow/_models/package.xml" in model_files
    assert not model_files - names, f"model files missing from the wheel: " \
        f"{sorted(model_files - names)}"
    # Nothing at the top of site-packages but the package and its metadata (no
    # top-level "models" in anyone's way).
    others = {name.split("/")[0] for name in names} - {"drake_pathfollow"}
    assert len(others) == 1 and others.pop().endswith(".dist-info"), sorted(names)


def test_the_installed_package_finds_its_own_models(installed):
    _, _, site, root = installed
    result = _Run([sys.executable, "-c", _PROBE], cwd=root,
                  env=_InstalledEnvironment(site))
    found = {key: Path(value) for key, value in json.loads(result.stdout).items()}
    for key, path in found.items():
        assert path.resolve().is_relative_to(site.resolve()), f"{key}: {path} is not " \
            f"in the installed folder {site}"
        assert path.exists(), f"{key}: {path} does not exist"
    assert found["models"] == (site / "drake_pathfollow" / "_models").resolve()


def test_simulate_runs_from_the_installed_wheel(installed):
    _, _, site, root = installed
    scenario = root / "scenario.yaml"
    scenario.write_text(SCENARIO)
    out = root / "out"
    env = _InstalledEnvironment(site)
    where = _Run([sys.executable, "-c", "import drake_pathfollow; "
                  "print(drake_pathfollow.__file__)"], cwd=root, env=env)
    assert Path(where.stdout.strip()).resolve().is_relative_to(site.resolve()), (
        f"drake_pathfollow imported from {where.stdout.strip()}, not from {site}")
    _Run([sys.executable, "-m", "drake_pathfollow.cli", "simulate", scenario,
          "--out", out], cwd=root, env=env)
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["path_completed"] is True


def test_an_install_without_its_models_says_so(installed):
    _, _, site, root = installed
    broken = root / "site_without_models"
    shutil.copytree(site, broken, ignore=shutil.ignore_patterns("_models"))
    # The robot's plant is the first thing any run builds from the models.
    result = subprocess.run(
        [sys.executable, "-c", "from drake_pathfollow.models import MakeRobotPlant; "
         "MakeRobotPlant()"],
        cwd=root, env=_InstalledEnvironment(broken), capture_output=True, text=True,
        timeout=120)
    assert result.returncode != 0
    expected = (f"drake_pathfollow: models folder not found at "
                f"{(broken / 'drake_pathfollow' / '_models').resolve()}; reinstall")
    assert expected in result.stderr, result.stderr[-3000:]
