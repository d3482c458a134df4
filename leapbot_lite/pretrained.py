"""Shipped weights: the trained inference path of one policy as a self-contained directory.

A bundle holds every trained part the closed loop needs and nothing else::

    BUNDLE/manifest.json          sha256 and size of every file, the command and commit that
                                  made it, the results it gave (verified before anything loads)
    BUNDLE/encoder/               encoder.json + encoder.safetensors (JEPA, LoRA merged)
    BUNDLE/isae/                  isae_config.json + model.safetensors
    BUNDLE/policy/                policy.json + model.safetensors (MoT, normalisers, text
                                  encoder), metrics.jsonl (its loss curves), summary.json (its
                                  training summary)
    BUNDLE/decoder/               optional: decoder_config.json + model.safetensors (the latent
                                  decoder probe, policy.decoder, trained on the same latents)

``BUNDLE/policy`` is an ordinary policy directory: its ``policy.json`` names the encoder and the
ISAE by paths relative to itself (``../encoder``, ``../isae``, never outside the bundle) and
records the world it was trained in, so ``leapbot eval --checkpoint BUNDLE/policy``, ``leapbot
play`` and :class:`~leapbot_lite.evaluation.agent.WorldActionAgent` use it as they use the
artifact cache. ``leapbot export-pretrained --checkpoint POLICY_DIR --out BUNDLE`` writes one
(:func:`export_pretrained`); ``--pretrained NAME`` is ``pretrained/NAME`` of the repository,
checked by :func:`verify_bundle`.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
import subprocess
from pathlib import Path

from leapbot_lite.config import ConfigError, check, repo_root
from leapbot_lite.io import atomic_write_json, file_sha256, read_json

BUNDLE_FORMAT = 1
MANIFEST = "manifest.json"
SUMMARY = "summary.json"  # the policy stage's training summary (done.json's "summary")
# the files of each part
PARTS = {"encoder": ("encoder.json", "encoder.safetensors"),
         "isae": ("isae_config.json", "model.safetensors"),
         "policy": ("policy.json", "model.safetensors", "metrics.jsonl", SUMMARY)}
OPTIONAL_PARTS = {"decoder": ("decoder_config.json", "model.safetensors")}


def bundle_dir(name: str) -> Path:
    """``pretrained/NAME`` of the repository (``NAME`` a plain name, e.g. ``small``)."""
    check(isinstance(name, str) and name.isidentifier(), "--pretrained",
          "a plain name of a directory under pretrained/ (e.g. small)", name)
    return repo_root() / "pretrained" / name


def _commit() -> str | None:
    try:
        out = subprocess.run(["git", "-C", str(repo_root()), "rev-parse", "HEAD"],
                             capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.TimeoutExpired):
        return None
    return out.stdout.strip() or None


def export_pretrained(policy_dir: str | Path, out: str | Path, command: str = "",
                      results: dict | None = None, trained_by: str = "",
                      decoder: str | Path | None = None) -> dict:
    """Copy the inference path of ``policy_dir`` (and the ``decoder`` artifact, if given) into
    the bundle ``out`` (new or empty); return its manifest. Written into a temporary sibling and
    renamed, so a bundle is whole or absent."""
    from leapbot_lite.evaluation.evaluate import policy_world, read_policy_record
    from leapbot_lite.policy.stages import policy_source, training_summary

    policy_dir, out = Path(policy_dir), Path(out)
    check(not out.exists() or (out.is_dir() and not any(out.iterdir())), "--out",
          "a new or empty directory", f"{out}: exists and is not empty")
    rec = read_policy_record(policy_dir)
    sources = {"encoder": policy_source(policy_dir, rec, "encoder"),
               "isae": policy_source(policy_dir, rec, "isae"), "policy": policy_dir}
    parts = dict(PARTS)
    if decoder is not None:
        sources["decoder"], parts["decoder"] = Path(decoder), OPTIONAL_PARTS["decoder"]
        done = Path(decoder) / "done.json"
        dec_lat = read_json(done, "a stage record").get("deps", {}).get("latents") if (
            done.is_file()) else None
        check(dec_lat is not None and Path(dec_lat).resolve() == Path(
            rec["latents"].get("path", "")).resolve(), "--decoder",
              f"a decoder trained on the policy's latents {rec['latents'].get('path')}", dec_lat)
    world = policy_world(policy_dir)
    tmp = out.with_name(f".{out.name}.partial")
    shutil.rmtree(tmp, ignore_errors=True)
    files = {}
    from leapbot_lite.engine.checkpoint import verify_recorded_digest

    try:
        for part, names in parts.items():
            (tmp / part).mkdir(parents=True)
            for name in names:
                if (part, name) == ("policy", SUMMARY):
                    atomic_write_json(tmp / part / name, training_summary(policy_dir))
                    continue
                src = sources[part] / name
                check(src.is_file(), f"{part} artifact", f"a directory with {name}",
                      str(sources[part]))
                verify_recorded_digest(src)  # the file its stage recorded
                if (part, name) != ("policy", "policy.json"):
                    shutil.copyfile(src, tmp / part / name)
        own = json.loads(json.dumps(rec))
        own["latents"]["sources"] = {"encoder": {"path": "../encoder"},
                                     "isae": {"path": "../isae"}}
        own["latents"].pop("path", None)
        own["world"] = dataclasses.asdict(world)
        atomic_write_json(tmp / "policy" / "policy.json", own)
        for part, names in parts.items():
            for name in names:
                p = tmp / part / name
                files[f"{part}/{name}"] = {"sha256": file_sha256(p), "bytes": p.stat().st_size}
        manifest = {"format": BUNDLE_FORMAT, "kind": "leapbot-pretrained", "files": files,
                    "bytes": sum(f["bytes"] for f in files.values()),
                    "command": command, "commit": _commit(), "trained_by": trained_by,
                    # the artifacts it came from, as SCALE/STAGE-KEY (no path of this machine)
                    "source": {k: f"{Path(v).resolve().parent.name}/{Path(v).resolve().name}"
                               for k, v in sources.items()},
                    "results": results or {}}
        atomic_write_json(tmp / MANIFEST, manifest)
        if out.exists():
            out.rmdir()
        tmp.rename(out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return manifest


def verify_bundle(path: str | Path) -> dict:
    """The manifest of bundle ``path`` after checking it: the format, every listed file present
    with its sha256 (paths inside the bundle only), and no file of ``PARTS`` unlisted. A
    ``ConfigError`` names the first file that fails."""
    path = Path(path)
    check((path / MANIFEST).is_file(), "pretrained bundle", f"a directory with {MANIFEST}",
          str(path))
    man = read_json(path / MANIFEST, "a pretrained-weights manifest (JSON object)")
    check(isinstance(man, dict) and man.get("format") == BUNDLE_FORMAT
          and man.get("kind") == "leapbot-pretrained", f"{path / MANIFEST} format",
          f"{BUNDLE_FORMAT} (kind leapbot-pretrained)",
          man.get("format") if isinstance(man, dict) else type(man).__name__)
    files = man.get("files")
    want = {f"{part}/{name}" for part, names in PARTS.items() for name in names}
    if isinstance(files, dict) and any(f.startswith("decoder/") for f in files):
        want |= {f"decoder/{name}" for name in OPTIONAL_PARTS["decoder"]}
    check(isinstance(files, dict) and set(files) == want, f"{path / MANIFEST} files",
          sorted(want), sorted(files) if isinstance(files, dict) else files)
    root = path.resolve()
    for rel, entry in files.items():
        p = (path / rel).resolve()
        check(p.is_relative_to(root) and p.is_file(), f"{path / MANIFEST} {rel}",
              "a file inside the bundle", str(p))
        sha = entry.get("sha256") if isinstance(entry, dict) else None
        if file_sha256(p) != sha:
            raise ConfigError(f"{p}: sha256 expected {sha} (the bundle's manifest), got "
                              f"{file_sha256(p)}: a corrupt or modified file")
    return man


def policy_of(path: str | Path) -> Path:
    """The policy directory of a verified bundle (``BUNDLE/policy``)."""
    verify_bundle(path)
    return Path(path) / "policy"


def decoder_beside(policy_dir: str | Path) -> Path | None:
    """The latent decoder shipped with a bundle's policy (``BUNDLE/policy`` -> ``BUNDLE/decoder``),
    or None for a policy outside a bundle or a bundle without one."""
    bundle = Path(policy_dir).resolve().parent
    if Path(policy_dir).resolve().name != "policy" or not (bundle / MANIFEST).is_file():
        return None
    return decoder_of(bundle)


def decoder_of(path: str | Path) -> Path | None:
    """The latent decoder directory of a verified bundle, or None when it ships none."""
    man = verify_bundle(path)
    return Path(path) / "decoder" if "decoder/model.safetensors" in man["files"] else None
