"""Exports: exact golden output per table and format, escaping, and LaTeX that compiles."""

from __future__ import annotations

import io
import json
import os
import shutil
import subprocess
from pathlib import Path

import pandas as pd
import pytest

import scoring
from scoring import build_table, export, latex_escape

GOLDEN = Path(__file__).parent / "golden"
REGENERATE = os.environ.get("VITACEVAL_REGENERATE_GOLDEN") == "1"
CASES = {
    "success-matrix": dict(tasks=["peg_insertion", "cap_twist", "vase_wipe", "book_flip"]),
    "task-detail": dict(task="peg_insertion"),
    "long-horizon": dict(task="make_hamburger"),
    "ablation": dict(reference="ViTacFormer"),
}
EXT = {"csv": "csv", "latex": "tex", "md": "md", "json": "json"}


def _check_golden(name: str, text: str) -> None:
    """Rounded formats must match byte for byte; full-precision ones to 1e-12."""
    path = GOLDEN / name
    if REGENERATE:
        path.write_text(text, encoding="utf-8")
    want = path.read_text(encoding="utf-8")
    hint = f"{name} changed (rerun with VITACEVAL_REGENERATE_GOLDEN=1 if intended)"
    if name.endswith(".json"):
        assert _close(json.loads(text), json.loads(want)), hint
    elif name.endswith(".csv"):
        assert text.splitlines()[0] == want.splitlines()[0], hint  # provenance line
        pd.testing.assert_frame_equal(pd.read_csv(io.StringIO(text), comment="#"),
                                      pd.read_csv(io.StringIO(want), comment="#"), rtol=1e-12)
    else:
        assert text == want, hint


def _close(a, b) -> bool:
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(_close(a[k], b[k]) for k in a)
    if isinstance(a, list):
        return isinstance(b, list) and len(a) == len(b) and all(map(_close, a, b))
    if isinstance(a, float) and isinstance(b, float):
        return a == pytest.approx(b, rel=1e-12, abs=1e-15)
    return a == b


@pytest.fixture(scope="module")
def tables(paper_trials):
    return {name: build_table(name, paper_trials, **kw) for name, kw in CASES.items()}


@pytest.mark.parametrize("fmt", list(EXT))
@pytest.mark.parametrize("name", list(CASES))
def test_golden_output(tables, name, fmt):
    opts = {"ci": True, "highlight": "paper"} if fmt in ("latex", "md") else {}
    _check_golden(f"{name}.{EXT[fmt]}", export(tables[name], fmt, **opts))


def test_csv_frame_columns(tables):
    frame = tables["task-detail"].frame
    assert list(frame.columns[:6]) == ["policy", "role", "n", "stage 1", "stage 2", "hns"]
    back = pd.read_csv(io.StringIO(export(tables["task-detail"], "csv", ci=True)),
                       comment="#")
    pd.testing.assert_frame_equal(back[["policy", "n", "hns"]], frame[["policy", "n", "hns"]],
                                  check_dtype=False)


def test_json_shape(tables):
    doc = json.loads(export(tables["long-horizon"], "json"))
    row = doc["rows"][0]
    assert {"policy", "n", "stage_means", "hns", "success"} <= set(row)
    assert set(row["success"]["strict"]) == {"k", "n", "rate", "ci_low", "ci_high"}
    assert len(row["stage_means"]) == 11
    meta = doc["meta"]
    assert meta["rubric_fingerprint"] and meta["data_hash"] and "betting" in meta["intervals"]["hns"]


def test_options_change_the_numbers(tables):
    t = tables["long-horizon"]
    assert "0.61" in export(t, "md", truncate=True) and "0.62" in export(t, "md")
    assert "[" not in export(t, "md", ci=False).split("\n\n")[1]
    assert "0.619" in export(t, "md", digits=3)
    assert "textbf" not in export(t, "latex", highlight="none")
    assert "cellcolor" not in export(t, "latex", highlight="bold")
    assert r"\cellcolor{green!25}" in export(t, "latex", highlight="paper")
    head = export(t, "latex").splitlines()[0]
    assert head.startswith("% vitaceval table=long-horizon") and t.meta["data_hash"] in head
    with pytest.raises(scoring.UnknownNameError, match="format"):
        export(t, "xlsx")


NASTY = r"A&B_%$#{}~^\ <x>|y"


def test_latex_escape_covers_specials():
    assert latex_escape("50% & $x_1$") == r"50\% \& \$x\_1\$"


@pytest.fixture(scope="module")
def nasty_trials(paper_trials):
    df = paper_trials.to_frame()
    df["policy"] = df["policy"].replace({"ACT": NASTY, "DP": "Ünïcode—policy"})
    return scoring.TrialSet.from_frame(df, paper_trials.benchmark)


@pytest.mark.skipif(shutil.which("pdflatex") is None, reason="pdflatex not installed")
def test_every_table_compiles_with_pdflatex(nasty_trials, tmp_path):
    bodies = []
    for name, kw in CASES.items():
        t = build_table(name, nasty_trials, **kw)
        bodies.append(export(t, "latex", ci=True, highlight="paper"))
    doc = "\n".join([
        r"\documentclass{article}", r"\usepackage[T1]{fontenc}", r"\usepackage[utf8]{inputenc}",
        r"\usepackage{booktabs}", r"\usepackage[table]{xcolor}", r"\usepackage{graphicx}",
        r"\begin{document}", *bodies,
        r"\end{document}"])
    (tmp_path / "t.tex").write_text(doc, encoding="utf-8")
    run = subprocess.run(["pdflatex", "-interaction=nonstopmode", "-halt-on-error", "t.tex"],
                         cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stdout[-3000:]
    assert (tmp_path / "t.pdf").stat().st_size > 1000
    assert "Missing" not in run.stdout and "Undefined control sequence" not in run.stdout
