"""Pipeline stages: caching by config hash, prerequisites, overrides, resume, file lock."""

import dataclasses
import json
import threading
import time

import pytest

from leapbot_lite.config import ConfigError
from leapbot_lite.engine import pipeline
from leapbot_lite.engine.pipeline import (
    StageSpec,
    ensure,
    is_done,
    run_stage,
    stage_config,
    stage_key,
)

BUILDS: list[tuple[str, bool]] = []  # (stage, resume flag) per build call
FAIL_ONCE: set[str] = set()


@dataclasses.dataclass
class Inner:
    lr: float = 0.1


@dataclasses.dataclass
class FakeConfig:
    x: int = 1
    inner: Inner = dataclasses.field(default_factory=Inner)

    def __post_init__(self):
        if self.x < 0:
            raise ConfigError(f"x: expected >= 0, got {self.x}")


def fake_config(scale, **overrides):
    return dataclasses.replace(FakeConfig(x=1 if scale == "toy" else 2), **overrides)


def fake_build(ctx):
    BUILDS.append((ctx.name, ctx.resume))
    partial = ctx.out_dir / "partial.txt"
    resumed_from = partial.read_text() if partial.exists() else None
    partial.write_text("half")
    if ctx.name in FAIL_ONCE:
        FAIL_ONCE.discard(ctx.name)
        raise RuntimeError("killed")
    time.sleep(0.2)
    deps = {
        k: json.loads((v / "done.json").read_text())["summary"]["x"] for k, v in ctx.deps.items()
    }
    return {
        "x": ctx.config.x,
        "deps": deps,
        "resumed_from": resumed_from,
        "steps": 1,
        "final_loss": 0.0,
    }


REF = (f"{__name__}:fake_config", f"{__name__}:fake_build")


@pytest.fixture(autouse=True)
def fake_stages(monkeypatch, tmp_path):
    monkeypatch.setenv("LEAPBOT_ARTIFACTS", str(tmp_path / "artifacts"))
    monkeypatch.setattr(
        pipeline,
        "STAGES",
        {"a": StageSpec((), *REF), "b": StageSpec(("a",), *REF), "c": StageSpec(("a", "b"), *REF)},
    )
    BUILDS.clear()
    FAIL_ONCE.clear()


def test_ensure_builds_prerequisites_once_and_caches(tmp_path):
    out = ensure("c", "toy", progress=False)
    assert [s for s, _ in BUILDS] == ["a", "b", "c"]
    assert (
        out.parent == tmp_path / "artifacts" / "toy" and out.name.startswith("c-") and is_done(out)
    )
    assert json.loads((out / "done.json").read_text())["summary"]["deps"] == {"a": 1, "b": 1}
    assert ensure("c", "toy") == out and len(BUILDS) == 3  # cached: nothing rebuilt
    assert pipeline.all_deps("c") == ["a", "b"]


def test_overrides_change_the_hash_downstream():
    base = {s: stage_key(s, "toy") for s in "abc"}
    changed = {s: stage_key(s, "toy", {"a": {"x": 5}}) for s in "abc"}
    assert all(base[s] != changed[s] for s in "abc")
    assert stage_key("a", "toy", {"b": {"x": 5}}) == base["a"]  # upstream unaffected
    assert stage_key("a", "small") != base["a"]
    out = ensure("b", "toy", {"a": {"x": 5}})
    assert json.loads((out / "done.json").read_text())["summary"]["deps"] == {"a": 5}


def test_interrupted_stage_is_resumed_not_trusted():
    FAIL_ONCE.add("a")
    with pytest.raises(RuntimeError, match="killed"):
        ensure("a", "toy")
    out = pipeline.artifacts_root() / "toy" / stage_key("a", "toy")
    assert (out / "partial.txt").exists() and not is_done(out)
    ensure("a", "toy")
    summary = json.loads((out / "done.json").read_text())["summary"]
    assert summary["resumed_from"] == "half" and BUILDS == [("a", True), ("a", True)]


def test_concurrent_ensure_builds_once():
    outs = []
    threads = [threading.Thread(target=lambda: outs.append(ensure("a", "toy"))) for _ in range(3)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(set(outs)) == 1 and [s for s, _ in BUILDS] == ["a"]


def test_run_stage_removes_stale_done_marker(tmp_path):
    out = tmp_path / "manual"
    run_stage("a", "toy", out, {}, steps=3)
    assert json.loads((out / "done.json").read_text())["steps_override"] == 3
    FAIL_ONCE.add("a")
    with pytest.raises(RuntimeError):
        run_stage("a", "toy", out, {}, steps=3, resume=False)
    assert not is_done(out)  # a failed rebuild never looks finished


def test_stage_config_overrides_are_validated():
    assert stage_config("a", "toy", x=3).x == 3
    assert stage_config("a", "toy", **{"inner.lr": 0.5}).inner.lr == 0.5
    with pytest.raises(ConfigError, match=r"a\.y: expected a field of FakeConfig"):
        stage_config("a", "toy", y=1)
    with pytest.raises(ConfigError, match=r"a\.inner\.mu: expected a field of Inner"):
        stage_config("a", "toy", **{"inner.mu": 1})
    with pytest.raises(ConfigError, match="x: expected >= 0"):
        stage_config("a", "toy", x=-1)
    with pytest.raises(ConfigError, match="stage"):
        stage_config("zzz", "toy")
    with pytest.raises(ConfigError, match="overrides"):
        ensure("a", "toy", {"nope": {"x": 1}})


def test_substitute_feeds_consumers_another_prerequisite(tmp_path, monkeypatch):
    """The no-Stage-I ablation: consumers of 'b' get 'a' in its place, under a new key."""
    import dataclasses as dc

    from leapbot_lite.engine import pipeline as pl

    @dc.dataclass
    class Cfg:
        x: int = 0

    built = {}

    def build(ctx):
        built[ctx.name] = {k: str(v) for k, v in ctx.deps.items()}
        return {}

    monkeypatch.setitem(pl.__dict__, "_load", lambda ref: {"cfg": lambda scale, **kw: Cfg(**kw),
                                                            "build": build}[ref])
    monkeypatch.setattr(pl, "STAGES", {"a": pl.StageSpec((), "cfg", "build"),
                                       "b": pl.StageSpec(("a",), "cfg", "build"),
                                       "c": pl.StageSpec(("b",), "cfg", "build")})
    monkeypatch.setenv("LEAPBOT_ARTIFACTS", str(tmp_path))
    normal = pl.ensure("c", "toy")
    sub = {"substitute": {"b": "a"}}
    other = pl.ensure("c", "toy", overrides=sub)
    assert normal != other
    assert pl.stage_key("a", "toy") in built["c"]["b"]  # c's 'b' is the 'a' artifact
    import pytest

    from leapbot_lite.config import ConfigError

    with pytest.raises(ConfigError, match="substitute"):
        pl.ensure("c", "toy", overrides={"substitute": {"b": "nope"}})
