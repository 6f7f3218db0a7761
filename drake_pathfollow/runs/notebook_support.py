"""What the notebooks in ``notebooks/`` share: whether they run for a user or under test,
and where the repository's models and a run's outputs are.

``tests/test_notebooks.py`` sets ``DRAKE_PATHFOLLOW_NOTEBOOK_TEST=1``; the notebooks then
shorten their runs (``passes = 3 if running_as_notebook else 1``) but execute every cell,
as RussTedrake/manipulation's notebooks do with their flag of the same name.
"""

import os
from pathlib import Path

from drake_pathfollow.analysis.display_units import DisplayUnit

# The environment variable the notebook test sets to "1".
NOTEBOOK_TEST_VARIABLE = "DRAKE_PATHFOLLOW_NOTEBOOK_TEST"

# True for a user in Jupyter, False under the notebook test.
running_as_notebook = os.environ.get(NOTEBOOK_TEST_VARIABLE) != "1"

# The checkout this package is in (this file is drake_pathfollow/runs/notebook_support.py):
# the notebooks and out/ are there. The models are not looked for here but through
# ModelsDirectory(), which also finds the copy an installed wheel carries.
REPOSITORY_ROOT = Path(__file__).resolve().parents[2]


def ScenarioFile(name: str) -> Path:
    """The shipped scenario ``models/scenarios/<name>.yaml`` (in the folder of
    :func:`drake_pathfollow.models.ModelsDirectory`).

    Raises:
        ValueError: no such scenario (the message lists the shipped ones).
        FileNotFoundError: the models folder is missing.
    """
    # Here, not at the top: models imports pydrake, which a notebook that only wants
    # running_as_notebook need not wait for.
    from drake_pathfollow.models import ModelsDirectory

    scenarios = ModelsDirectory() / "scenarios"
    filename = scenarios / f"{name}.yaml"
    if not filename.is_file():
        shipped = sorted(p.stem for p in scenarios.glob("*.yaml"))
        raise ValueError(f"no scenario '{name}' in {scenarios} (shipped: {shipped})")
    return filename


# Where notebooks write instead of the checkout when set (the notebook test points it at
# a temporary folder, so a test run leaves nothing in the clone).
OUTPUT_ROOT_VARIABLE = "DRAKE_PATHFOLLOW_NOTEBOOK_OUT"


def OutputDirectory(name: str) -> Path:
    """``out/notebooks/<name>/`` in the checkout (``out/`` is git-ignored, the only place
    in the repository a notebook may write to), or in the current folder when the
    package is installed rather than checked out (a wheel's would be inside
    site-packages), or ``<$DRAKE_PATHFOLLOW_NOTEBOOK_OUT>/<name>/`` when that is set;
    created."""
    if not name or Path(name).name != name:
        raise ValueError(f"output directory name must be one plain folder name, got {name!r}")
    root = os.environ.get(OUTPUT_ROOT_VARIABLE)
    checkout = (REPOSITORY_ROOT / "pyproject.toml").is_file()
    directory = (Path(root) if root else
                 (REPOSITORY_ROOT if checkout else Path.cwd()) / "out" / "notebooks") / name
    directory.mkdir(parents=True, exist_ok=True)
    return directory


def EveryNthLine(n: int, say=print):
    """A ``progress`` callable for SimulateScenario / RunScenario that passes on only the
    first of every ``n`` lines (they come every 0.25 s of simulated time: a notebook
    wants one every few seconds)."""
    if int(n) != n or n < 1:
        raise ValueError(f"n must be a positive integer, got {n!r}")
    count = 0

    def Say(line: str) -> None:
        nonlocal count
        if count % n == 0:
            say(line)
        count += 1

    return Say


# The metrics a notebook tables (each shown in analysis.display_units' unit of its key).
METRIC_KEYS = (
    "path_completed",
    "converged_at_s",
    "overshoot_m",
    "cross_track_rms_m",
    "cross_track_max_m",
    "tracking_cross_track_rms_m",
    "tracking_cross_track_max_m",
    "speed_target_mps",
    "speed_mean_mps",
    "speed_std_mps",
    "speed_max_mps",
    "orientation_error_max_rad",
    "roll_error_max_rad",
    "ik_alpha_min",
    "final_position_error_m",
    "tick_compute_p99_s",
    "realtime_factor",
)


def MetricsMarkdown(metrics: dict, keys=METRIC_KEYS) -> str:
    """A Markdown table of ``metrics`` (ComputeMetrics' dict): one row per key of
    ``keys``, in the key's display unit; a value that is None shows the reason the
    metrics give for it."""
    lines = ["| metric | value | unit |", "|---|---:|---|"]
    reasons = metrics.get("reasons", {})
    for key in keys:
        if key not in metrics:
            raise ValueError(f"MetricsMarkdown: no metric '{key}' in the metrics given")
        scale, unit = DisplayUnit(key)
        value = metrics[key]
        if value is None:
            text = f"— ({reasons.get(key, 'not computed')})"
        elif isinstance(value, bool):
            text = "yes" if value else "no"
        else:
            text = f"{value * scale:.4g}"
        lines.append(f"| `{key}` | {text} | {unit} |")
    return "\n".join(lines)
