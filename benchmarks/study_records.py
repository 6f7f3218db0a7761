"""What the benchmarks that run as studies (closed_loop, compare, smoothness) share: a
study record as the benchmark's result, the run's environment, and the JSON file."""

import json
import platform
from datetime import datetime, timezone
from pathlib import Path


def ResultOf(record: dict, **missing) -> dict:
    """The case's result; a case its worker could not even return from (a lost worker)
    is an error without metrics (and ``missing``'s keys, e.g. series=None)."""
    return record["result"] or {"case": record["case"], "metrics": {},
                                "error": record["error"], "wall_s": record["wall_s"],
                                **missing}


def Environment(**extra) -> dict:
    """When and on what the benchmark ran, with ``extra`` (e.g. jobs, wall_s)."""
    return {"date": datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
            "python": platform.python_version(), "machine": platform.machine(), **extra}


def WriteJson(filename: Path, environment: dict, results: list) -> None:
    Path(filename).write_text(
        json.dumps({"environment": environment, "results": results}, indent=2,
                   sort_keys=True, default=str))
