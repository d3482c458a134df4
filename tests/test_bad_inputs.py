"""Malformed invocations and files across every ``leapbot`` verb: each one is refused with exit
code 2 and ONE line on stderr naming the problem, no traceback, and nothing on disk changes.

Most cases run in-process through ``cli.main``; a few run ``.venv/bin/leapbot`` as a real
process. The fixtures are tiny: a 2-step ``toy-regression`` stage, a 5-step world episode, and
hand-written JSON files. Verbs whose work would start if a refusal were missing have that work
replaced by a function that raises, so a missing check fails fast instead of running.
"""

import hashlib
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from leapbot_lite import cli

LEAPBOT = Path(sys.executable).with_name("leapbot")

# work that must not start before the arguments are checked: verb -> dotted attribute
GUARDS = {
    "reproduce": "leapbot_lite.engine.pipeline.ensure",
    "eval": "leapbot_lite.evaluation.evaluate.evaluate",
    "bench": "leapbot_lite.sim.bench_render.bench_render",
    "play": "leapbot_lite.viewer.cli_play.make_server",
    "export-pretrained": "leapbot_lite.pretrained.export_pretrained",
}


@pytest.fixture(scope="module")
def fx(tmp_path_factory):
    """Paths the cases refer to as ``{name}`` (each test works on a copy: ``tree``)."""
    from leapbot_lite.data.demos import _entry
    from leapbot_lite.data.episodes import new_manifest, write_episode, write_manifest
    from leapbot_lite.sim import Expert, WorldConfig, make_env, rollout

    root = tmp_path_factory.mktemp("bad_inputs")
    tree = root / "tree"  # everything the cases must leave untouched
    tree.mkdir()
    p = {"tree": tree, "artifacts": tree / "artifacts"}
    p["artifacts"].mkdir()

    p["stage"] = tree / "toy_stage"  # a finished stage of another kind than the one asked for
    argv = ["train", "toy-regression", "--steps", "2", "--out", str(p["stage"]), "--no-progress"]
    assert cli.main(argv) == 0

    env = make_env(WorldConfig.preset("toy"))
    ep = rollout(env, Expert(env), seed=0, max_steps=5)
    p["dataset"] = tree / "dataset"
    info = write_episode(p["dataset"] / "episode_000000.npz", ep)
    manifest = new_manifest({"kind": "demos", "seed": 0}, env.model_signature())
    manifest["episodes"].append(_entry(0, ep["meta"], info))
    write_manifest(p["dataset"], manifest)

    p["file"] = tree / "a_file.txt"
    p["file"].write_text("a regular file\n")
    p["foreign"] = tree / "foreign"
    p["foreign"].mkdir()
    (p["foreign"] / "notes.txt").write_text("somebody else's files\n")
    p["missing"] = tree / "no_such_dir"

    p["corrupt_policy"] = tree / "corrupt_policy"
    p["corrupt_policy"].mkdir()
    (p["corrupt_policy"] / "policy.json").write_text('{"format_version": ')
    p["fake_policy"] = tree / "fake_policy"
    p["fake_policy"].mkdir()
    (p["fake_policy"] / "policy.json").write_text(json.dumps({"format_version": 999}))

    p["corrupt_results"] = tree / "corrupt_results"
    p["corrupt_results"].mkdir()
    (p["corrupt_results"] / "results.json").write_text('{"version": 1, "scale": ')
    p["list_results"] = tree / "list_results"
    p["list_results"].mkdir()
    (p["list_results"] / "results.json").write_text("[1, 2, 3]\n")

    from leapbot_lite.evaluation.reproduce import ReproduceConfig, results_header

    p["other_results"] = tree / "other_results"  # a finished record with other settings
    p["other_results"].mkdir()
    other = dict(results_header("toy", ReproduceConfig.preset("toy")), evaluations={"x": {}})
    other["config"]["episodes"] += 1
    (p["other_results"] / "results.json").write_text(json.dumps(other))

    p["corrupt_manifest"] = tree / "corrupt_manifest"
    shutil.copytree(p["dataset"], p["corrupt_manifest"])
    (p["corrupt_manifest"] / "manifest.json").write_text('{"format": "leapbot')
    p["traversal"] = tree / "traversal"
    p["traversal"].mkdir()
    bad = dict(manifest, episodes=[dict(manifest["episodes"][0],
                                        file="../dataset/episode_000000.npz")])
    (p["traversal"] / "manifest.json").write_text(json.dumps(bad))
    p["corrupt_npz"] = tree / "corrupt.npz"
    p["corrupt_npz"].write_bytes(b"not a zip archive")
    p["html_dir"] = tree / "page.html"  # a directory where --record would write a file
    p["html_dir"].mkdir()
    return p


def tree_digest(root: Path) -> dict[str, str]:
    """Relative path -> sha256 of every file (and ``dir`` for every directory) under ``root``."""
    out = {}
    for path in sorted(root.rglob("*")):
        rel = str(path.relative_to(root))
        out[rel] = "dir" if path.is_dir() else hashlib.sha256(path.read_bytes()).hexdigest()
    return out


# (id, argv with {name} placeholders, substrings the error line must contain)
CASES = [
    # the command line itself
    ("unknown-verb", ["fly"], ["fly"]),
    ("eval-missing-required", ["eval"], ["--checkpoint"]),
    # demos
    ("demos-bad-scale", ["demos", "--scale", "huge", "--out", "{new}"], ["huge"]),
    ("demos-episodes-not-int", ["demos", "--episodes", "x", "--out", "{new}"], ["'x'"]),
    ("demos-episodes-zero", ["demos", "--episodes", "0", "--out", "{new}"], ["episodes"]),
    ("demos-set-unknown-field", ["demos", "--episodes", "1", "--set", "gravity=3",
                                 "--out", "{new}"], ["gravity"]),
    ("demos-set-without-equals", ["demos", "--episodes", "1", "--set", "image_size",
                                  "--out", "{new}"], ["image_size"]),
    ("demos-perturb-without-equals", ["demos", "--episodes", "1", "--perturb", "lighting",
                                      "--out", "{new}"], ["lighting"]),
    ("demos-perturb-unknown-axis", ["demos", "--episodes", "1", "--perturb", "gravity=0.5",
                                    "--out", "{new}"], ["gravity"]),
    ("demos-perturb-out-of-range", ["demos", "--episodes", "1", "--perturb", "lighting=2",
                                    "--out", "{new}"], ["lighting"]),
    ("demos-workers-zero", ["demos", "--episodes", "1", "--workers", "0", "--out", "{new}"],
     ["--workers"]),
    ("demos-out-at-a-file", ["demos", "--episodes", "1", "--out", "{file}"], ["a_file.txt"]),
    ("demos-into-foreign-dir", ["demos", "--episodes", "1", "--out", "{foreign}"], ["foreign"]),
    ("demos-into-a-stage-dir", ["demos", "--episodes", "1", "--out", "{stage}"], ["toy_stage"]),
    # expert
    ("expert-episodes-zero", ["expert", "--episodes", "0"], ["--episodes"]),
    ("expert-episodes-negative", ["expert", "--episodes", "-3"], ["--episodes"]),
    ("expert-episodes-not-int", ["expert", "--episodes", "many"], ["'many'"]),
    ("expert-seed-negative", ["expert", "--episodes", "1", "--seed", "-1"], ["--seed"]),
    ("expert-bad-scale", ["expert", "--episodes", "1", "--scale", "huge"], ["huge"]),
    ("expert-perturb-without-equals", ["expert", "--episodes", "1", "--perturb", "lighting"],
     ["lighting"]),
    ("expert-perturb-unknown-axis", ["expert", "--episodes", "1", "--perturb", "gravity=1"],
     ["gravity"]),
    # bench
    ("bench-unknown-name", ["bench", "nosuch"], ["nosuch"]),
    ("bench-seconds-negative", ["bench", "render", "--seconds", "-1"], ["--seconds"]),
    ("bench-seconds-zero", ["bench", "render", "--seconds", "0"], ["--seconds"]),
    ("bench-seconds-not-number", ["bench", "render", "--seconds", "abc"], ["'abc'"]),
    ("bench-bad-scale", ["bench", "render", "--scale", "huge"], ["huge"]),
    # train
    ("train-unknown-stage", ["train", "nosuch", "--out", "{new}"], ["nosuch"]),
    ("train-bad-scale", ["train", "toy-regression", "--scale", "huge", "--out", "{new}"],
     ["huge"]),
    ("train-set-unknown-field", ["train", "toy-regression", "--set", "hiden=4", "--out", "{new}"],
     ["hiden"]),
    ("train-set-without-equals", ["train", "toy-regression", "--set", "hidden", "--out",
                                  "{new}"], ["hidden"]),
    ("train-set-bad-type", ["train", "toy-regression", "--set", "hidden=4.5", "--out", "{new}"],
     ["hidden"]),
    ("train-steps-zero", ["train", "toy-regression", "--steps", "0", "--out", "{new}"],
     ["--steps"]),
    ("train-steps-not-int", ["train", "toy-regression", "--steps", "2.5", "--out", "{new}"],
     ["'2.5'"]),
    ("train-out-at-a-file", ["train", "toy-regression", "--steps", "2", "--out", "{file}"],
     ["a_file.txt"]),
    ("train-into-another-stage-dir", ["train", "demos", "--set", "episodes=1", "--out",
                                      "{stage}", "--no-progress"], ["toy_stage"]),
    ("train-into-a-dataset-dir", ["train", "toy-regression", "--steps", "2", "--out",
                                  "{dataset}", "--no-progress"], ["dataset"]),
    # view
    ("view-missing-path", ["view", "{missing}"], ["no_such_dir"]),
    ("view-port-out-of-range", ["view", "{dataset}", "--port", "70000"], ["--port"]),
    ("view-episode-negative", ["view", "{dataset}", "--episode", "-1", "--record",
                               "{new}.html"], ["--episode"]),
    ("view-episode-out-of-range", ["view", "{dataset}", "--episode", "9", "--record",
                                   "{new}.html"], ["episode"]),
    ("view-corrupt-manifest", ["view", "{corrupt_manifest}", "--record", "{new}.html"],
     ["manifest.json"]),
    ("view-traversal-manifest", ["view", "{traversal}", "--record", "{new}.html"],
     ["../dataset/episode_000000.npz"]),
    ("view-corrupt-episode", ["view", "{corrupt_npz}", "--record", "{new}.html"],
     ["corrupt.npz"]),
    ("view-record-not-html", ["view", "{dataset}", "--record", "{new}.txt"], [".html"]),
    ("view-record-at-a-dir", ["view", "{dataset}", "--record", "{html_dir}"], ["page.html"]),
    # eval
    ("eval-missing-checkpoint", ["eval", "--checkpoint", "{missing}"], ["no_such_dir"]),
    ("eval-checkpoint-not-a-policy", ["eval", "--checkpoint", "{stage}"], ["toy_stage"]),
    ("eval-corrupt-policy-json", ["eval", "--checkpoint", "{corrupt_policy}"], ["policy.json"]),
    ("eval-foreign-policy-format", ["eval", "--checkpoint", "{fake_policy}"], ["format_version"]),
    ("eval-episodes-zero", ["eval", "--checkpoint", "expert", "--episodes", "0"],
     ["--episodes"]),
    ("eval-seed-negative", ["eval", "--checkpoint", "expert", "--seed", "-2"], ["--seed"]),
    ("eval-euler-steps-zero", ["eval", "--checkpoint", "expert", "--euler-steps", "0"],
     ["--euler-steps"]),
    ("eval-execute-zero", ["eval", "--checkpoint", "expert", "--execute", "0"], ["--execute"]),
    ("eval-temperature-negative", ["eval", "--checkpoint", "expert", "--temperature", "-0.5"],
     ["--temperature"]),
    ("eval-save-episodes-negative", ["eval", "--checkpoint", "expert", "--save-episodes", "-1"],
     ["--save-episodes"]),
    ("eval-perturb-without-equals", ["eval", "--checkpoint", "expert", "--perturb", "camera"],
     ["camera"]),
    ("eval-perturb-out-of-range", ["eval", "--checkpoint", "expert", "--perturb", "camera=1.5"],
     ["camera"]),
    ("eval-bad-scale", ["eval", "--checkpoint", "expert", "--scale", "huge"], ["huge"]),
    ("eval-save-at-a-file", ["eval", "--checkpoint", "expert", "--save", "{file}"],
     ["a_file.txt"]),
    ("eval-save-into-a-dataset", ["eval", "--checkpoint", "expert", "--save", "{dataset}"],
     ["dataset"]),
    # reproduce
    ("reproduce-unknown-ablation", ["reproduce", "--ablations", "bogus", "--out", "{new}"],
     ["bogus"]),
    ("reproduce-episodes-zero", ["reproduce", "--episodes", "0", "--out", "{new}"],
     ["--episodes"]),
    ("reproduce-episodes-negative", ["reproduce", "--episodes", "-4", "--out", "{new}"],
     ["--episodes"]),
    ("reproduce-paper-scale", ["reproduce", "--scale", "paper", "--out", "{new}"], ["paper"]),
    ("reproduce-bad-scale", ["reproduce", "--scale", "huge", "--out", "{new}"], ["huge"]),
    ("reproduce-out-at-a-file", ["reproduce", "--out", "{file}"], ["a_file.txt"]),
    ("reproduce-out-below-a-file", ["reproduce", "--out", "{file}/run"], ["a_file.txt"]),
    ("reproduce-corrupt-results", ["reproduce", "--out", "{corrupt_results}"], ["results.json"]),
    ("reproduce-results-not-a-dict", ["reproduce", "--out", "{list_results}"], ["results.json"]),
    # play
    ("play-port-out-of-range", ["play", "--checkpoint", "expert", "--port", "70000"], ["--port"]),
    ("play-unbindable-host", ["play", "--checkpoint", "expert", "--host", "no-such-host.invalid"],
     ["--host"]),
    ("play-missing-checkpoint", ["play", "--checkpoint", "{missing}"], ["no_such_dir"]),
    ("play-corrupt-policy-json", ["play", "--checkpoint", "{corrupt_policy}"], ["policy.json"]),
    ("play-foreign-policy-format", ["play", "--checkpoint", "{fake_policy}"], ["format_version"]),
    ("play-bad-scale", ["play", "--scale", "huge"], ["huge"]),
    ("play-seed-negative", ["play", "--checkpoint", "expert", "--seed", "-1"], ["--seed"]),
    ("play-save-at-a-file", ["play", "--checkpoint", "expert", "--save", "{file}"], ["a_file.txt"]),
    ("play-save-into-a-dataset", ["play", "--checkpoint", "expert", "--save", "{dataset}"],
     ["dataset"]),
    ("reproduce-results-other-settings", ["reproduce", "--scale", "toy", "--out",
                                          "{other_results}"], ["results.json", "--force"]),
    ("export-missing-checkpoint", ["export-pretrained", "--checkpoint", "{missing}", "--out",
                                   "{new}"], ["no_such_dir"]),
    ("export-foreign-policy-format", ["export-pretrained", "--checkpoint", "{fake_policy}",
                                      "--out", "{new}"], ["format_version"]),
    ("export-out-at-a-file", ["export-pretrained", "--checkpoint", "{fake_policy}", "--out",
                              "{file}"], ["a_file.txt"]),
    ("eval-checkpoint-and-pretrained", ["eval", "--checkpoint", "expert", "--pretrained",
                                        "small"], ["exactly one"]),
    ("eval-pretrained-not-a-name", ["eval", "--pretrained", "../small"], ["plain name"]),
    ("eval-pretrained-not-shipped", ["eval", "--pretrained", "nosuchbundle"], ["nosuchbundle"]),
    ("play-pretrained-not-a-name", ["play", "--pretrained", "a/b"], ["plain name"]),
]


def expand(argv: list[str], fx: dict, new: Path) -> list[str]:
    names = {k: str(v) for k, v in fx.items()} | {"new": str(new)}
    return [a.format(**names) for a in argv]


@pytest.fixture()
def tree(fx, tmp_path) -> dict:
    """A private copy of the fixture tree (a case that wrongly writes cannot affect another);
    ``{new}`` is a path in an empty ``outs`` directory."""
    copy = tmp_path / "tree"
    shutil.copytree(fx["tree"], copy, symlinks=True)
    p = {k: copy / v.relative_to(fx["tree"]) if v.is_relative_to(fx["tree"]) else v
         for k, v in fx.items()}
    p["outs"] = tmp_path / "outs"
    p["outs"].mkdir()
    return p


def refuse_work(*args, **kwargs):
    raise RuntimeError("work started before the arguments were checked")


@pytest.mark.parametrize("case", CASES, ids=[c[0] for c in CASES])
def test_refused_with_one_line_and_nothing_changed(case, tree, capsys, monkeypatch):
    name, argv, needles = case
    fx = tree
    monkeypatch.setenv("LEAPBOT_ARTIFACTS", str(fx["artifacts"]))
    monkeypatch.delenv("LEAPBOT_DEBUG", raising=False)
    if argv[0] in GUARDS:
        monkeypatch.setattr(GUARDS[argv[0]], refuse_work)
    argv = expand(argv, fx, fx["outs"] / name)
    before = tree_digest(fx["tree"])
    capsys.readouterr()
    try:
        rc = cli.main(argv)
    except SystemExit as e:
        rc = e.code
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.strip()]
    assert rc == 2, f"{argv}: rc {rc}, stderr:\n{err}"
    assert "Traceback" not in err
    assert len(lines) == 1, f"{argv}: expected one line on stderr, got:\n{err}"
    assert "error" in lines[0] and all(n in lines[0] for n in needles), lines[0]
    assert tree_digest(fx["tree"]) == before, f"{argv} changed files it was refused on"
    assert not any(fx["outs"].iterdir()), f"{argv} created its --out"


def test_the_table_covers_every_verb():
    assert len(CASES) >= 40
    assert {c[1][0] for c in CASES} >= set(cli.COMMANDS)


def run_leapbot(args: list[str], fx: dict, timeout: float = 60) -> tuple[int, str, float]:
    env = {**os.environ, "LEAPBOT_ARTIFACTS": str(fx["artifacts"]), "LEAPBOT_PROGRESS": "0"}
    env.pop("LEAPBOT_DEBUG", None)
    t0 = time.perf_counter()
    proc = subprocess.run([str(LEAPBOT), *args], env=env, capture_output=True, text=True,
                          timeout=timeout)
    return proc.returncode, proc.stderr, time.perf_counter() - t0


# run as real processes: what a user sees end to end
PROCESS_CASES = [
    ("corrupt-policy", ["eval", "--checkpoint", "{corrupt_policy}"], "policy.json"),
    ("corrupt-results", ["reproduce", "--out", "{corrupt_results}"], "results.json"),
    ("bench-seconds", ["bench", "render", "--seconds", "-1"], "--seconds"),
    ("argparse", ["eval", "--checkpoint", "expert", "--episodes", "two"], "'two'"),
    ("demos-set", ["demos", "--episodes", "1", "--set", "image_size", "--out", "{new}"],
     "image_size"),
]


@pytest.mark.parametrize("case", PROCESS_CASES, ids=[c[0] for c in PROCESS_CASES])
def test_a_real_process_prints_one_line(case, tree):
    name, argv, needle = case
    fx = tree
    before = tree_digest(fx["tree"])
    rc, err, _ = run_leapbot(expand(argv, fx, fx["outs"] / name), fx)
    lines = [line for line in err.splitlines() if line.strip()]
    assert rc == 2 and "Traceback" not in err and len(lines) == 1, err
    assert needle in lines[0]
    assert tree_digest(fx["tree"]) == before


@pytest.mark.parametrize("host", ["999.1.1.1", "no-such-host.invalid"])
def test_an_unbindable_host_fails_fast(host, fx):
    """The viewer checks it can bind ``--host`` before it starts a server (which would retry
    forever)."""
    rc, err, wall = run_leapbot(["view", str(fx["dataset"]), "--host", host], fx, timeout=5)
    lines = [line for line in err.splitlines() if line.strip()]
    assert rc == 2 and "Traceback" not in err and len(lines) == 1, err
    assert "--host" in lines[0] and host in lines[0] and wall < 5


def test_debug_shows_the_traceback(fx, monkeypatch):
    """``LEAPBOT_DEBUG=1``: a user error is raised as is, for a developer's traceback."""
    from leapbot_lite.config import ConfigError

    monkeypatch.setenv("LEAPBOT_DEBUG", "1")
    with pytest.raises(ConfigError, match="--seconds"):
        cli.main(["bench", "render", "--seconds", "-1"])


def test_a_bug_is_not_dressed_as_a_user_error(monkeypatch):
    """An unexpected exception inside a command keeps its traceback."""
    from leapbot_lite import bench

    def broken(args):
        raise TypeError("a bug")

    monkeypatch.setattr(bench, "run", broken)
    with pytest.raises(TypeError, match="a bug"):
        cli.main(["bench", "render"])


@pytest.mark.parametrize("error, needle", [
    (FileNotFoundError(2, "No such file or directory", "/data/run7/config.json"),
     "/data/run7/config.json: No such file or directory"),
    (IsADirectoryError(21, "Is a directory", "/data/out.json"), "/data/out.json"),
    (json.JSONDecodeError("Expecting value", '{"a": ', 6), "invalid JSON"),
    (ValueError("two\nlines"), None),
])
def test_os_and_json_errors_fall_back_to_one_line(error, needle, monkeypatch, capsys):
    """An OS error on a path, or JSON that does not parse, that no command turned into a clear
    message is still one line; other exceptions keep their traceback."""
    from leapbot_lite import bench

    def fail(args):
        raise error

    monkeypatch.setattr(bench, "run", fail)
    if needle is None:
        with pytest.raises(type(error)):
            cli.main(["bench", "render"])
        return
    assert cli.main(["bench", "render"]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0] and lines[0].startswith("leapbot bench: error:")


def test_help_still_works(capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(["eval", "--help"])
    assert e.value.code == 0 and "--checkpoint" in capsys.readouterr().out


def test_ctrl_c_is_one_line_and_exit_130(monkeypatch, capsys):
    """Ctrl-C during a command: one line saying how to resume, exit code 130, no traceback."""
    import leapbot_lite.sim.cli_expert as expert

    def interrupted(args):
        raise KeyboardInterrupt

    monkeypatch.setattr(expert, "run", interrupted)
    monkeypatch.delenv("LEAPBOT_DEBUG", raising=False)
    assert cli.main(["expert", "--episodes", "1"]) == 130
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "interrupted" in err and "Traceback" not in err
