"""Frozen results: stamping a table with the snapshot it came from, and comparing snapshots.

A snapshot is frozen trial data (the tidy CSV) and the rubric it was scored with; the tables
of a snapshot are built from that alone, so the same snapshot gives the same bytes whenever
it is exported. Comparing two snapshots says which numbers changed, cell by cell, and which
trials changed (by trial id and version).
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping
from dataclasses import replace

import pandas as pd

from ._scores import summarize
from ._tables import Table, _combine
from ._trials import TrialSet


def stamp_snapshot(table: Table, *, snapshot_id: int, name: str, trials_hash: str) -> Table:
    """The table with ``meta["snapshot"]`` = {id, name, trials_hash}: its provenance line
    then names the snapshot too (see :func:`scoring._export.provenance_comment`)."""
    meta = {**table.meta, "snapshot": {"id": int(snapshot_id), "name": str(name),
                                       "trials_hash": str(trials_hash)}}
    return replace(table, meta=meta)


def combined_fingerprint(task_fingerprints: Mapping[str, str]) -> str:
    """The rubric fingerprint a table over these tasks carries (one task: its own)."""
    return _combine(dict(task_fingerprints))


def snapshot_words(meta: Mapping) -> str:
    """The provenance words of a snapshot stamp (empty without one); the name is a JSON string
    with ``<``, ``>`` and ``&`` escaped, so no comment syntax can be closed by it."""
    snap = meta.get("snapshot")
    if not snap:
        return ""
    quoted = (json.dumps(snap["name"], ensure_ascii=False).replace("<", "\\u003c")
              .replace(">", "\\u003e").replace("&", "\\u0026"))
    return f" snapshot={snap['id']} name={quoted} trials=sha256:{snap['trials_hash']}"


def cell_numbers(trials: TrialSet) -> pd.DataFrame:
    """Every number the tables report per (task, policy), in long form.

    Columns: ``task``, ``policy``, ``column``, ``value``. ``column`` is ``n``, ``stage i``
    (mean effective score of stage i), ``hns`` (mean HNS), ``success:C`` (success rate under
    criterion C) and ``interventions`` (trials with an intervention). Intervals are left out:
    they move whenever the numbers they bound move.
    """
    rows = []
    for c in summarize(trials, intervals=False):
        values = [("n", float(c.n))]
        values += [(f"stage {i}", m) for i, m in enumerate(c.stage_means, 1)]
        values.append(("hns", c.hns))
        values += [(f"success:{name}", r.rate) for name, r in c.success.items()]
        values.append(("interventions", float(c.interventions)))
        rows += [(c.task, c.policy, col, float(v)) for col, v in values]
    return pd.DataFrame(rows, columns=["task", "policy", "column", "value"])


def compare_numbers(old: TrialSet, new: TrialSet) -> pd.DataFrame:
    """The numbers that differ between two trial sets: ``task``, ``policy``, ``column``,
    ``old``, ``new`` (None where the cell or column exists on one side only).

    Values are compared exactly: the same trials give the same bits (summaries are computed
    from canonical outcome counts), so any difference is a change in the data or the rubric.
    """
    key = ["task", "policy", "column"]
    merged = cell_numbers(old).merge(cell_numbers(new), on=key, how="outer",
                                     suffixes=("_old", "_new"), sort=False)
    out = []
    for task, policy, column, a, b in merged[key + ["value_old", "value_new"]].itertuples(
            index=False):
        a, b = _value(a), _value(b)
        if a != b:
            out.append((task, policy, column, a, b))
    return pd.DataFrame(out, columns=key + ["old", "new"])


def compare_trials(old: Iterable[Mapping], new: Iterable[Mapping]) -> dict[str, list[dict]]:
    """Trials added, removed and changed between two snapshots' trial lists (each item a
    mapping with at least ``id`` and ``version``); a changed trial lists both versions."""
    before = {int(t["id"]): dict(t) for t in old}
    after = {int(t["id"]): dict(t) for t in new}
    changed = [{**after[i], "old_version": before[i]["version"],
                "new_version": after[i]["version"], "old_outcome": before[i].get("outcome"),
                "new_outcome": after[i].get("outcome")}
               for i in sorted(before.keys() & after.keys())
               if before[i]["version"] != after[i]["version"]]
    return {"added": [after[i] for i in sorted(after.keys() - before.keys())],
            "removed": [before[i] for i in sorted(before.keys() - after.keys())],
            "changed": changed}


def _value(v) -> float | None:
    """A merged value; NaN is a cell or column the other side lacks (cells have n ≥ 1)."""
    return None if v is None or pd.isna(v) else float(v)
