"""``vitaceval table`` and ``vitaceval audit`` as a user runs them."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from .conftest import DATA

TRIALS = str(DATA / "vitacformer_trials.csv")


def run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "app", *args], capture_output=True, text=True,
                          timeout=120)


def test_table_json_has_rows_and_meta():
    out = run("table", "task-detail", "--trials", TRIALS, "--task", "cap_twist", "--format", "json")
    assert out.returncode == 0, out.stderr
    doc = json.loads(out.stdout)
    ours = next(r for r in doc["rows"] if r["policy"] == "ViTacFormer")
    assert ours["stage_means"] == pytest.approx([3.0, 2.9]) and ours["n"] == 10
    assert ours["success"]["success"]["k"] == 10
    assert doc["meta"]["data_hash"] and doc["meta"]["rubric_fingerprint"]


def test_table_latex_and_truncation():
    out = run("table", "long-horizon", "--trials", TRIALS, "--format", "latex", "--truncate",
              "--highlight", "paper")
    assert out.returncode == 0, out.stderr
    assert r"\cellcolor{green!25}" in out.stdout and "0.61" in out.stdout


def test_bad_trial_file_names_file_line_and_field(tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("task,policy,trial,stage,score,intervention\npeg_insertion,ACT,1,1,7,false\n"
                   "peg_insertion,ACT,1,2,2,false\n")
    out = run("table", "success-matrix", "--trials", str(bad))
    assert out.returncode == 2 and out.stdout == ""
    assert f"{bad}: line 2, field 'score': '7' is not an integer score 0–3" in out.stderr


def test_unknown_task_and_reference():
    out = run("table", "task-detail", "--trials", TRIALS, "--task", "nope")
    assert out.returncode == 2 and "unknown task 'nope'" in out.stderr
    out = run("table", "ablation", "--trials", TRIALS, "--reference", "ACT")
    assert out.returncode == 2 and "no declared ablations" in out.stderr


def test_audit_paper_reports_book_flip_dp():
    out = run("audit", "--paper")
    assert out.returncode == 1
    assert "tab:book-flip-results · DP · hns" in out.stdout and "1 error(s)" in out.stdout
