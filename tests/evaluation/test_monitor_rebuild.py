"""The fourth split's held-out cells rebuild byte for byte from the committed traffic through
``sncm.monitor`` (the command its README gives), and its report carries the honest evaluation's
figures: both delay counts, the inherited cells, the AUROC interval, the two baselines."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from sncm.evaluation.monitor_cli import main

RESULTS = Path(__file__).resolve().parents[2] / "benchmarks" / "results" / "monitor_stops"


@pytest.mark.slow
def test_the_fourth_split_rebuilds_byte_for_byte(tmp_path):
    argv = [
        "report",
        "--split",
        "4",
        "--run",
        str(RESULTS / "traffic"),
        "--panel-dir",
        str(tmp_path / "none"),
    ]
    assert main([*argv, "--out", str(tmp_path), "--part", "held_out"]) == 0
    assert (tmp_path / "cells.jsonl").read_bytes() == (RESULTS / "cells.jsonl").read_bytes()
    part = json.loads((tmp_path / "results.json").read_text())["parts"]["held_out"]
    committed = json.loads((RESULTS / "results.json").read_text())["parts"]["held_out"]
    assert part == committed
    assert part["auroc_ci95"][0] < part["auroc"] <= part["auroc_ci95"][1]
    assert set(part["baselines"]) == {"heading_rule", "plain_share"}
    assert part["median_delay_all_passages"] is not None and part["inherited"]
    live = json.loads((tmp_path / "results.json").read_text())["live"]
    assert all(c["agree"] for c in live if c["available"])  # the replay gives the live /monitor verdicts
    report = (tmp_path / "report.md").read_text()
    assert "heading_rule" in report and "every passage" in report and "inherited" in report
