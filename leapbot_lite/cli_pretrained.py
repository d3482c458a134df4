"""``leapbot export-pretrained --checkpoint POLICY_DIR --out pretrained/NAME [--results FILE]``:
write the inference path of a trained policy as a bundle of shipped weights
(:mod:`leapbot_lite.pretrained`), with the sha256 of every file and, from ``--results`` (a
``leapbot eval --json`` line or a ``results.json``), the figures it gave."""

from __future__ import annotations

import argparse
import json
import shlex
import sys

from leapbot_lite.config import check


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--checkpoint", required=True, help="a policy artifact directory")
    parser.add_argument("--out", required=True, help="the bundle directory (new or empty)")
    parser.add_argument("--results", default=None,
                        help="a JSON file of the figures these weights gave (recorded)")
    parser.add_argument("--json", action="store_true", help="end with one JSON line")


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
    command = "leapbot " + " ".join(shlex.quote(a) for a in sys.argv[2:]) if sys.argv[1:2] == [
        "export-pretrained"] else ""
    man = export_pretrained(args.checkpoint, args.out, command=command, results=results)
    summary = {"out": str(args.out), "files": len(man["files"]), "bytes": man["bytes"],
               "commit": man["commit"]}
    print(json.dumps(summary) if args.json else
          f"wrote {args.out}: {summary['files']} files, {man['bytes'] / 1e6:.1f} MB")
    return 0
