"""``leapbot export-pretrained --checkpoint POLICY_DIR --out pretrained/NAME [--results FILE]``:
write the inference path of a trained policy as a bundle of shipped weights
(:mod:`leapbot_lite.pretrained`), with the sha256 of every file and, from ``--results`` (a
``leapbot eval --json`` line or a ``results.json``), the figures it gave."""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from pathlib import Path

from leapbot_lite.config import check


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
    from leapbot_lite.evaluation.evaluate import check_out_dir, read_policy_record
    from leapbot_lite.io import read_json
    from leapbot_lite.policy.stages import POLICY_FORMAT
    from leapbot_lite.pretrained import export_pretrained

    check_out_dir(args.out, "--out")
    version = read_policy_record(args.checkpoint).get("format_version")
    check(version == POLICY_FORMAT, f"{args.checkpoint}/policy.json format_version",
          POLICY_FORMAT, version)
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
