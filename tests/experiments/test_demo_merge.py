"""The concurrent demo's parent: merging each hand's part, and naming a hand that failed."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from inhand.experiments.demo import PART_FILE, merge_parts, report_markdown


def _run(hand: str, method: str) -> dict:
    return {"hand": hand, "method": method, "units": "mm" if hand == "m2" else "deg", "training_sets": 2,
            "passive_mean_error": 0.2, "offline_mean_error": 0.3, "active_mean_error": 0.4,
            "active_first30_error": 0.5, "active_last30_error": 0.6, "passive_regions": {"all": 0.2},
            "passive_decision_error": 0.1, "paper": {}}


def test_merge_keeps_the_hands_that_finished_and_names_the_one_that_failed(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "m2").mkdir()
    part = {"runs": [_run("m2", "paper"), _run("m2", "improved")], "timings_s": {"online_s": 4.0}}
    (tmp_path / "m2" / PART_FILE).write_text(json.dumps(part))
    (tmp_path / "gr2").mkdir()
    (tmp_path / "gr2" / PART_FILE).write_text(json.dumps(part))  # stale: its process failed

    runs, timings = merge_parts(tmp_path, {"m2": 0, "gr2": 3})

    assert [(r["hand"], r["method"]) for r in runs] == [("m2", "paper"), ("m2", "improved")]
    assert timings == {"m2": {"online_s": 4.0}}
    assert not (tmp_path / "m2" / PART_FILE).exists()  # consumed
    err = capsys.readouterr().err
    assert "GR2 did not finish (exit 3)" in err and str(tmp_path / "gr2" / "logs") in err
    report = report_markdown(runs, timings, quick=True)
    assert "| M2 | improved | 2 |" in report and "GR2" not in report


def test_a_hand_that_exited_0_without_its_part_counts_as_failed(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert merge_parts(tmp_path, {"m2": 0}) == ([], {})
    assert "M2 did not finish (exit 0)" in capsys.readouterr().err
