"""`drake-pathfollow run --listen` refuses every spelling of "all interfaces" (a PC
listening on every interface takes EGM datagrams from any network the machine is on),
through the command line's own entry point, exit code 2 and one line, before anything
listens. In-process: nothing here runs against the wall clock (test_cli_run.py has the
runs and signals that do)."""

import pytest

from drake_pathfollow.cli import main
from test_cli_run import SCENARIO


@pytest.mark.parametrize("listen", ["0:6510", "0.0:6510", "0x0:6510", "0.0.0.0:6510",
                                    "[::]:6510", "[::0]:6510", "[::ffff:0.0.0.0]:6510"])
def test_every_spelling_of_all_interfaces_is_refused(tmp_path, listen, capsys):
    scenario = tmp_path / "scenario.yaml"
    scenario.write_text(SCENARIO)
    assert main(["run", str(scenario), "--listen", listen, "--out",
                 str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "every interface" in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "out").exists()
