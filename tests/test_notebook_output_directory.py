"""notebook_support.OutputDirectory: a checkout's out/notebooks/, and for an installed
package the current folder's (new-user audit: from a wheel it created
site-packages/out/notebooks/<name>)."""

import pytest

from drake_pathfollow.runs import notebook_support


def test_in_the_checkout_it_is_the_checkouts_out_folder(monkeypatch):
    monkeypatch.delenv(notebook_support.OUTPUT_ROOT_VARIABLE, raising=False)
    directory = notebook_support.OutputDirectory("probe_checkout")
    try:
        assert directory == notebook_support.REPOSITORY_ROOT / "out" / "notebooks" / \
            "probe_checkout"
    finally:
        directory.rmdir()


def test_installed_it_is_the_current_folders(tmp_path, monkeypatch):
    # An installed package's REPOSITORY_ROOT is site-packages: no pyproject.toml there.
    site = tmp_path / "site-packages"
    site.mkdir()
    monkeypatch.setattr(notebook_support, "REPOSITORY_ROOT", site)
    monkeypatch.delenv(notebook_support.OUTPUT_ROOT_VARIABLE, raising=False)
    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    assert notebook_support.OutputDirectory("gear_chamfering") == \
        work / "out" / "notebooks" / "gear_chamfering"
    assert not (site / "out").exists()


def test_the_variable_wins(tmp_path, monkeypatch):
    monkeypatch.setenv(notebook_support.OUTPUT_ROOT_VARIABLE, str(tmp_path / "elsewhere"))
    assert notebook_support.OutputDirectory("x") == tmp_path / "elsewhere" / "x"
    with pytest.raises(ValueError, match="one plain folder name"):
        notebook_support.OutputDirectory("../x")
