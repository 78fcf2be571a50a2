"""An arena leaderboard as a table and in each registered format (CSV, LaTeX, Markdown, JSON),
and an arena's raw pairs as CSV.

Leaderboard columns: ``rank``, ``policy``, ``ability`` (centred log-ability), ``ability_ci_low``,
``ability_ci_high``, ``rank_ci_low``, ``rank_ci_high``, ``pairs`` (pairs the policy played).
"""

from __future__ import annotations

import json
from collections.abc import Sequence

import pandas as pd

from ._csvsafe import neutralise_formulas
from ._export import latex_escape
from ._registry import format_spec

COLUMNS = ["rank", "policy", "ability", "ability_ci_low", "ability_ci_high", "rank_ci_low", "rank_ci_high",
           "pairs"]

PAIR_COLUMNS = ["pair", "task", "a", "b", "first", "preference", "reason", "initial_condition", "station", "site",
                "grader", "a_scores", "a_progress", "a_hns", "b_scores", "b_progress", "b_hns", "version",
                "created_at"]


def export_pairs(rows: Sequence[dict]) -> str:
    """Raw pairs as CSV, one row per pair (``PAIR_COLUMNS``; stage scores space-separated;
    text that a spreadsheet would run as a formula is neutralised)."""
    flat = []
    for r in rows:
        row = {k: r[k] for k in ("task", "a", "b", "first", "preference", "reason", "initial_condition", "station",
                                 "site", "grader", "version")}
        row["pair"], row["created_at"] = r["id"], str(r["created_at"])
        for side in ("A", "B"):
            trial = r["trials"].get(side, {})
            scores = trial.get("scores")
            row[f"{side.lower()}_scores"] = " ".join(map(str, scores)) if scores is not None else ""
            row[f"{side.lower()}_progress"] = trial.get("progress")
            row[f"{side.lower()}_hns"] = trial.get("hns")
        flat.append(row)
    frame = pd.DataFrame(flat, columns=PAIR_COLUMNS)
    return neutralise_formulas(frame).to_csv(index=False, lineterminator="\n")


def ranking_frame(rows: Sequence[dict]) -> pd.DataFrame:
    """One row per policy, best first, from :meth:`Ranking.rows` (module docstring)."""
    flat = [{"rank": r["rank"], "policy": r["policy"], "ability": r["ability"],
             "ability_ci_low": (r["ability_ci"] or (None, None))[0],
             "ability_ci_high": (r["ability_ci"] or (None, None))[1],
             "rank_ci_low": (r["rank_ci"] or (None, None))[0], "rank_ci_high": (r["rank_ci"] or (None, None))[1],
             "pairs": r["pairs"]} for r in rows]
    return pd.DataFrame(flat, columns=COLUMNS)


def export_ranking(rows: Sequence[dict], fmt: str, *, caption: str) -> str:
    """The leaderboard in ``fmt`` (a registered format name); numbers to 3 decimals except JSON."""
    spec = format_spec(fmt)
    frame = ranking_frame(rows)
    if spec.name == "json":
        return json.dumps({"rows": frame.to_dict(orient="records"), "caption": caption}, indent=2,
                          ensure_ascii=False) + "\n"
    if spec.name == "csv":
        return f"# {caption}\n" + neutralise_formulas(frame).to_csv(index=False, lineterminator="\n",
                                                                     float_format="%.3f")
    shown = frame.assign(
        ability=frame["ability"].map("{:.2f}".format),
        interval=[f"[{lo:.2f}, {hi:.2f}]" for lo, hi in zip(frame["ability_ci_low"], frame["ability_ci_high"],
                                                             strict=True)],
        ranks=[f"{lo}–{hi}" for lo, hi in zip(frame["rank_ci_low"], frame["rank_ci_high"], strict=True)],
    )[["rank", "policy", "ability", "interval", "ranks", "pairs"]]
    if spec.name == "md":
        return f"{shown.to_markdown(index=False)}\n\n{caption}\n"
    styler = shown.style.hide(axis="index").format(escape="latex").format_index(escape="latex", axis=1)
    body = styler.to_latex(hrules=True, column_format="rlcccr", position="htb", position_float="centering",
                           caption=latex_escape(caption), label="tab:arena")
    return body.replace("–", "--")
