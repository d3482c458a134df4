"""scripts/profile_stages.py: a stage's slice gives its phases and top functions as markdown."""

import importlib.util
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parent.parent / "scripts" / "profile_stages.py"


def _module():
    spec = importlib.util.spec_from_file_location("profile_stages", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_the_suite_slice_reports_its_phases_and_functions():
    pytest.importorskip("dm_control")
    report = _module().profile("suite", top=3)
    lines = report.splitlines()
    assert lines[0].startswith("### suite: ")
    render = next(x for x in lines if x.startswith("| rendering |"))
    seconds = float(render.split("|")[2])
    assert seconds > 0
    assert sum(x.startswith("| `") for x in lines) == 3  # the top functions by self time


def test_an_unknown_stage_is_one_line_and_exit_2(capsys):
    assert _module().main(["--stages", "demos,bogus"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--stages" in err[0] and "bogus" in err[0]
