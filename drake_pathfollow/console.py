"""The ``drake-pathfollow`` console script: :func:`drake_pathfollow.cli.main`, with a
Ctrl-C that comes while Python still imports the command (pydrake's import takes about
a second, before any handler of ours exists) said in one line, exit 130, instead of a
KeyboardInterrupt traceback (new-user QA). Once the command runs, it handles its own
signals (cli.StopFlag, and its own line for one before the run starts)."""

import importlib
import sys


def main() -> int:
    try:
        command = importlib.import_module("drake_pathfollow.cli").main
    except KeyboardInterrupt:
        print("interrupted: SIGINT while the command was starting: nothing was run",
              file=sys.stderr)
        return 130
    return command()
