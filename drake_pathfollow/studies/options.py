"""The command-line options of a program that runs its cases as a study (the benchmarks):
``--jobs``, ``--scheduler`` and ``--cache``, and the run they ask for."""

import argparse
import tempfile
from pathlib import Path
from typing import Any, Callable

from drake_pathfollow.studies.engine import RunStudy, StudyProgress


def AddStudyArguments(parser: argparse.ArgumentParser, *, jobs: int = 2) -> None:
    """--jobs (local workers), --scheduler (a running cluster) and --cache (keep results)."""
    parser.add_argument("--jobs", type=int, default=jobs,
                        help=f"worker processes of the local Dask cluster (default {jobs})")
    parser.add_argument("--scheduler", default=None,
                        help="run on the Dask cluster of this scheduler (tcp://host:8786) "
                             "instead of a local one")
    parser.add_argument("--cache", type=Path, default=None,
                        help="keep each case's result in DIR/cases as it finishes and load "
                             "those of the same case and code when run again (default: "
                             "every case runs, nothing is kept)")


def RunStudyFromArguments(cases: list, run_case: Callable[[Any], dict],
                          args: argparse.Namespace,
                          describe: Callable[[dict], str]) -> list[dict]:
    """The study's records (engine.RunStudy), in the order of ``cases``, run where the
    options say; ``describe(record)`` is the line printed as each case finishes.

    Without --cache the records go to a temporary folder removed at the end, so every
    case runs with the code as it is now.
    """

    def Report(progress: StudyProgress) -> None:
        if progress.record is None:
            print(f"{progress.skipped} cases loaded from {args.cache}", flush=True)
        else:
            print(f"[{progress.done}/{progress.total}] {describe(progress.record)}",
                  flush=True)

    if args.jobs < 1:
        raise SystemExit(f"--jobs must be >= 1, got {args.jobs}")
    with tempfile.TemporaryDirectory(prefix="study_cases_") as temporary:
        study = RunStudy(cases, run_case, args.cache or temporary, scheduler=args.scheduler,
                         workers=None if args.scheduler else args.jobs, progress=Report)
    return study.records
