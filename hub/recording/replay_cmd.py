"""``inhand-hub replay FILE.mcap``: re-run a recorded manipulation's perception and filter offline.

Refits the recorded location method on the training files the recording carries, feeds the
filter the pin frames each recorded decision used and compares the estimates with the
recorded ones (:func:`inhand.hub.recording.replay.replay`). Exit status 0 when they are the
same, 1 when they differ (with ``--method``: another model, so they may), 2 for a file that is
not a readable inhand recording of a manipulation (one line saying why).

Example::

    inhand-hub replay out/demo/m2/online-paper.mcap
"""

from __future__ import annotations

import argparse
import json

from inhand.hub.recording.replay import read_recording, replay


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", metavar="FILE.mcap", help="a recording of a manipulate run (online or offline)")
    parser.add_argument("--method", default=None, help="replay with this location method instead of the recorded one")
    parser.add_argument("--json", action="store_true", help="print the recorded and replayed estimates as JSON")


def main(args: argparse.Namespace) -> int:
    rec = read_recording(args.file)
    res = replay(rec, args.method)
    if args.json:
        print(json.dumps({"file": args.file, **res.as_dict()}, indent=2))
    else:
        cut = "" if res.complete else " (the recording ends early: replayed up to its last complete chunk)"
        verdict = ("the same estimates" if res.same else
                   f"estimates differ (max |difference| {res.max_difference:.4g} {res.units})")
        print(f"replay: {args.file}: {res.recorded.size} {res.mode} moves with {res.method}: {verdict}{cut}")
    return 0 if res.same or args.method else 1
