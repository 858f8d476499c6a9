"""The house's layers hold: the import-linter contracts of pyproject.toml (imports point down,
function-level ones included; no cycle inside a layer)."""

import os

import importlinter.cli as importlinter_cli

from conftest import ROOT


def test_imports_point_down_the_layers_and_close_no_circle(capsys):
    cwd = os.getcwd()
    os.chdir(ROOT)  # the contracts name the packages from the project's root
    try:
        code = importlinter_cli.lint_imports(config_filename=str(ROOT / "pyproject.toml"), no_cache=True)
    finally:
        os.chdir(cwd)
    report = capsys.readouterr().out
    assert code == 0, report
    assert "2 kept, 0 broken" in report
