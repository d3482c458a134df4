"""Shipped weights: the trained inference path of one policy as a self-contained directory.

A bundle holds ``manifest.json`` (sha256 and size of every file, the command and commit that
made it, the results it gave) and the parts in ``PARTS`` (``encoder/``: JEPA with LoRA merged;
``isae/``; ``policy/``; optionally ``decoder/``, the latent decoder probe). ``BUNDLE/policy`` is
an ordinary policy directory whose ``policy.json`` names the encoder and ISAE as ``../encoder``
and ``../isae``. ``leapbot export-pretrained --checkpoint POLICY_DIR --out BUNDLE [--results
FILE]`` writes one; ``--pretrained NAME`` is the repository's ``pretrained/NAME``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shlex
import shutil
import subprocess
import sys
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
    from leapbot_lite.engine.checkpoint import verify_recorded_digest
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
        rels = [f"{part}/{name}" for part, names in parts.items() for name in names]
        files = {rel: {"sha256": file_sha256(tmp / rel), "bytes": (tmp / rel).stat().st_size}
                 for rel in rels}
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


# ------------------------------------------------------------------- leapbot export-pretrained


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--checkpoint", required=True, help="a policy artifact directory")
    parser.add_argument("--out", required=True, help="the bundle directory (new or empty)")
    parser.add_argument("--results", default=None,
                        help="a JSON file of the figures these weights gave (recorded); of a "
                             "reproduce results.json, the evaluations of this policy")
    parser.add_argument("--decoder", default=None,
                        help="a decoder artifact directory trained on the policy's latents")
    parser.add_argument("--trained-by", default="",
                        help="the command that trained the policy (recorded)")
    parser.add_argument("--json", action="store_true", help="end with one JSON line")


def policy_results(record: dict, policy_dir: Path, source: str) -> dict:
    """The evaluations of a ``leapbot reproduce`` ``results.json`` that ran ``policy_dir``
    (matched by artifact name), without their per-episode lists: ``{"from": source, KEY: ...}``."""
    name = policy_dir.resolve().name
    out = {"from": source}
    for key, ev in record["evaluations"].items():
        if isinstance(ev, dict) and ev.get("policy") == name:
            out[key] = {k: v for k, v in ev.items() if k not in ("per_episode", "saved")}
    check(len(out) > 1, f"--results {source}", f"evaluations of the policy {name}",
          "none of that policy")
    return out


def run(args: argparse.Namespace) -> int:
    from leapbot_lite.evaluation.evaluate import check_out_dir, check_policy_format

    check_out_dir(args.out, "--out")
    check_policy_format(args.checkpoint)
    results = read_json(args.results, "a JSON object of results") if args.results else None
    check(results is None or isinstance(results, dict), "--results", "a JSON object",
          type(results).__name__)
    if results is not None and isinstance(results.get("evaluations"), dict):
        results = policy_results(results, Path(args.checkpoint), args.results)
    command = "leapbot " + " ".join(shlex.quote(a) for a in sys.argv[1:]) if sys.argv[1:2] == [
        "export-pretrained"] else ""
    man = export_pretrained(args.checkpoint, args.out, command=command, results=results,
                            trained_by=args.trained_by, decoder=args.decoder)
    summary = {"out": str(args.out), "files": len(man["files"]), "bytes": man["bytes"],
               "commit": man["commit"]}
    print(json.dumps(summary) if args.json else
          f"wrote {args.out}: {summary['files']} files, {man['bytes'] / 1e6:.1f} MB")
    return 0
