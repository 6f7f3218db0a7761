"""``python -m drake_pathfollow.egm.fake_controller``: the fake controller as a program."""

import sys

from drake_pathfollow.egm.fake_controller.cli import main

if __name__ == "__main__":
    sys.exit(main())
