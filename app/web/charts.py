"""Charts: tables and frames from the services → plotly Figures → JSON for the page.

Charts only draw numbers the scoring library computed; they never compute their own. Each
builder takes a DataFrame whose columns it documents and returns a plotly figure spec (the
plain ``{"data": [...], "layout": {...}}`` that plotly.js draws; ``plotly.graph_objects.Figure``
accepts and validates it, as the tests do); :func:`to_json` turns it into what
``static/js/charts.js`` hands to ``Plotly.newPlot``. Plain dicts, because plotly's Python
objects validate every attribute as they are set: 50–500 ms a chart, for a page that must
answer in 200 ms right after a grade.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import pandas as pd

# Okabe–Ito: distinguishable with the common colour-vision deficiencies.
PALETTE = ("#0072B2", "#E69F00", "#009E73", "#CC79A7", "#56B4E9", "#D55E00", "#7F7F7F",
           "#332288", "#88CCEE", "#117733", "#AA4499", "#44AA99")
FONT = "system-ui, -apple-system, Segoe UI, Roboto, Helvetica Neue, Arial, sans-serif"
MAX_RAW_POINTS = 60  # per policy; above this the points hide the interval they explain
Figure = dict[str, Any]  # {"data": [trace, ...], "layout": {...}}
HEAT_SCALE = [[0.0, "#fbe9e7"], [0.34, "#f6c38b"], [0.67, "#9fd3b0"], [1.0, "#17723a"]]


def policy_colors(policies: Sequence[str]) -> dict[str, str]:
    """One colour per policy, stable across the charts of a page (by sorted name)."""
    return {p: PALETTE[i % len(PALETTE)] for i, p in enumerate(sorted(set(policies)))}


def leaderboard_frame(rows: list[dict[str, Any]], criterion: str | None) -> pd.DataFrame:
    """Leaderboard rows (the API's JSON) as a frame: policy, role, n, hns, hns_ci_low,
    hns_ci_high, hns_values, stage_means, rate, rate_ci_low, rate_ci_high."""
    records = []
    for r in rows:
        succ = (r.get("success") or {}).get(criterion or "", {})
        records.append({
            "policy": r["policy"], "role": r.get("role", "baseline"), "n": r["n"],
            "hns": _nan(r.get("hns")), "hns_ci_low": _nan(r.get("hns_ci_low")),
            "hns_ci_high": _nan(r.get("hns_ci_high")), "hns_values": r.get("hns_values") or [],
            "stage_means": [_nan(x) for x in r.get("stage_means") or []],
            "rate": _nan(succ.get("rate")), "rate_ci_low": _nan(succ.get("ci_low")),
            "rate_ci_high": _nan(succ.get("ci_high")),
        })
    return pd.DataFrame(records, columns=[
        "policy", "role", "n", "hns", "hns_ci_low", "hns_ci_high", "hns_values", "stage_means",
        "rate", "rate_ci_low", "rate_ci_high"])


def ablation_frame(rows: list[dict[str, Any]], criterion: str) -> pd.DataFrame:
    """Ablation rows (the API's JSON) as a frame: task, policy, rate, rate_ci_low,
    rate_ci_high, k, n."""
    records = [{"task": r["task"], "policy": r["policy"], "k": r["success"][criterion]["k"],
                "n": r["success"][criterion]["n"], "rate": _nan(r["success"][criterion]["rate"]),
                "rate_ci_low": _nan(r["success"][criterion]["ci_low"]),
                "rate_ci_high": _nan(r["success"][criterion]["ci_high"])} for r in rows]
    return pd.DataFrame(records, columns=["task", "policy", "rate", "rate_ci_low",
                                          "rate_ci_high", "k", "n"])


def hns_chart(frame: pd.DataFrame, *, title: str = "Mean HNS with 95% interval") -> Figure:
    """Mean HNS per policy with its interval as error bars, and the trials as faint points.

    ``frame``: ``policy``, ``hns``, ``hns_ci_low``, ``hns_ci_high``, ``hns_values`` (list).
    """
    colors = policy_colors(frame["policy"])
    policies = list(frame["policy"])
    data = []
    for i, r in enumerate(frame.itertuples(index=False)):
        values = [float(v) for v in r.hns_values]
        if 0 < len(values) <= MAX_RAW_POINTS:
            data.append(_trace(
                "scatter", x=(i + np.asarray(_jitter(len(values), seed=i))).round(3).tolist(),
                y=values, mode="markers", showlegend=False, name=f"{r.policy} trials",
                marker={"size": 6, "color": colors[r.policy], "opacity": 0.3},
                hovertemplate=f"{_esc(r.policy)}: trial HNS %{{y:.2f}}<extra></extra>",
            ))
        data.append(_trace(
            "scatter", x=[i], y=[float(r.hns)], mode="markers", showlegend=False, name=r.policy,
            marker={"size": 13, "color": colors[r.policy], "symbol": "diamond",
                    "line": {"width": 1.5, "color": "#ffffff"}},
            error_y=_error(r.hns, r.hns_ci_low, r.hns_ci_high, colors[r.policy]),
            hovertemplate=(f"<b>{_esc(r.policy)}</b><br>HNS %{{y:.3f}} (n = {r.n})<br>95% "
                           f"interval [{_f(r.hns_ci_low)}, {_f(r.hns_ci_high)}]<extra></extra>"),
        ))
    return _figure(data, title=title,
                   yaxis={"range": [-0.03, 1.03], "title": _title("HNS"), "dtick": 0.25},
                   xaxis={"tickvals": list(range(len(policies))), "ticktext": policies,
                          "zeroline": False, "range": [-0.6, len(policies) - 0.4],
                          "automargin": True})


def stage_heatmap(frame: pd.DataFrame, stage_names: Sequence[str], *,
                  title: str = "Mean score per stage (0–3)") -> Figure:
    """Policies × stages, each cell the mean effective score.

    ``frame``: ``policy`` and ``stage_means`` (a list, one mean per stage).
    """
    z = [[float(v) for v in r] for r in frame["stage_means"]]
    labels = _stage_labels(stage_names)
    names = [list(stage_names) for _ in z]
    text = [[("–" if np.isnan(v) else f"{v:.1f}") for v in row] for row in z]
    heat = _trace(
        "heatmap", z=z, x=labels, y=list(frame["policy"]), zmin=0, zmax=3,
        colorscale=[list(stop) for stop in HEAT_SCALE], text=text, texttemplate="%{text}",
        textfont={"size": 12}, xgap=2, ygap=2, customdata=names,
        colorbar={"title": {"text": "mean"}, "tickvals": [0, 1, 2, 3], "thickness": 12},
        hovertemplate="%{y}<br>stage %{x}: %{customdata}<br>mean %{z:.2f}<extra></extra>",
    )
    return _figure([heat], title=title, height=max(240, 90 + 34 * len(frame)),
                   margin={"l": 130, "b": 50},
                   yaxis={"autorange": "reversed", "automargin": True},
                   xaxis={"automargin": True, "type": "category",
                          "title": _title("stage" if len(stage_names) > 4 else None)})


def win_rate_heatmap(policies: Sequence[str], rates: Sequence[Sequence[float | None]], *,
                     title: str = "Win rate of row against column (a tie counts half)") -> Figure:
    """Policies × policies, each cell the row policy's share of its pairs against the column's."""
    z = [[None if v is None else float(v) for v in row] for row in rates]
    text = [["–" if v is None else f"{v:.0%}" for v in row] for row in rates]
    heat = _trace(
        "heatmap", z=z, x=list(policies), y=list(policies), zmin=0, zmax=1, colorscale="RdBu",
        text=text, texttemplate="%{text}", textfont={"size": 12}, xgap=2, ygap=2,
        colorbar={"title": {"text": "win rate"}, "thickness": 12},
        hovertemplate="%{y} against %{x}: %{z:.0%}<extra></extra>",
    )
    return _figure([heat], title=title, height=max(260, 110 + 34 * len(policies)),
                   margin={"l": 130, "b": 90},
                   yaxis={"autorange": "reversed", "automargin": True, "type": "category"},
                   xaxis={"automargin": True, "type": "category"})


def funnel_chart(frame: pd.DataFrame, *,
                 title: str = "Share of trials with each stage scored ≥ 1") -> Figure:
    """Long-horizon stage funnel: per policy, the share of trials in which each stage succeeded.

    ``frame``: ``policy``, ``stage`` (1-based), ``name``, ``share``, ``k``, ``n``.
    """
    colors = policy_colors(frame["policy"])
    data = []
    stage_names: dict[int, str] = {}
    for policy, group in frame.groupby("policy", sort=False):
        group = group.sort_values("stage")
        stage_names.update(zip(group["stage"].tolist(), group["name"], strict=True))
        data.append(_trace(
            "scatter", x=group["stage"].tolist(), y=group["share"].astype(float).tolist(),
            mode="lines+markers", name=policy,
            line={"color": colors[policy], "width": 2.5}, marker={"size": 8},
            customdata=[[int(k), int(n), str(name)] for k, n, name
                        in zip(group["k"], group["n"], group["name"], strict=True)],
            hovertemplate=(f"<b>{_esc(policy)}</b><br>stage %{{x}}: %{{customdata[2]}}<br>"
                           "%{customdata[0]}/%{customdata[1]} trials (%{y:.0%})<extra></extra>"),
        ))
    stages = sorted(stage_names)
    return _figure(data, title=title, legend={"orientation": "h", "x": 1, "xanchor": "right",
                                              "y": 1.02, "yanchor": "bottom"},
                   yaxis={"range": [0, 1.05], "tickformat": ".0%", "title": _title("trials")},
                   xaxis={"tickvals": stages, "automargin": True, "zeroline": False,
                          "ticktext": _stage_labels([stage_names[i] for i in stages]),
                          "title": _title("stage" if len(stages) > 4 else None)})


def ablation_chart(frame: pd.DataFrame, task_names: dict[str, str], *,
                   title: str = "Success rate: reference and ablations") -> Figure:
    """Grouped bars per task (like the paper's ablation figure), Wilson intervals as error bars.

    ``frame``: ``task``, ``policy``, ``rate``, ``rate_ci_low``, ``rate_ci_high``, ``k``, ``n``.
    """
    colors = policy_colors(frame["policy"])
    data = []
    for policy, group in frame.groupby("policy", sort=False):
        data.append(_trace(
            "bar", x=[task_names.get(t, t) for t in group["task"]],
            y=group["rate"].astype(float).tolist(), name=policy,
            marker={"color": colors[policy]},
            error_y={"type": "data", "symmetric": False,
                     "array": (group["rate_ci_high"] - group["rate"]).tolist(),
                     "arrayminus": (group["rate"] - group["rate_ci_low"]).tolist(),
                     "color": "#444", "thickness": 1.2, "width": 4},
            customdata=[[int(k), int(n)] for k, n in zip(group["k"], group["n"], strict=True)],
            hovertemplate=(f"<b>{_esc(policy)}</b><br>%{{x}}: %{{customdata[0]}}/"
                           "%{customdata[1]} (%{y:.0%})<extra></extra>"),
        ))
    spec = _figure(data, title=title, legend=True,
                   yaxis={"range": [0, 1.05], "tickformat": ".0%",
                          "title": _title("success rate")})
    spec["layout"].update(barmode="group", bargap=0.25, bargroupgap=0.06)
    return spec


def trace_frame(trace: dict[str, Any], kind: str) -> pd.DataFrame:
    """One episode's ``kind`` ("action" or "tactile") traces from an evaluation report, long:
    frame, channel, recorded, predicted (raw units, as the report stores them)."""
    part = trace.get(kind) or {}
    recorded, predicted = part.get("recorded") or [], part.get("predicted") or []
    width = len(recorded[0]) if recorded else 0
    names = list(part.get("names") or []) or [f"{kind} {i}" for i in range(width)]
    frames = list(trace.get("frame") or range(len(recorded)))
    records = [{"frame": f, "channel": names[c], "recorded": rec[c], "predicted": pred[c]}
               for f, rec, pred in zip(frames, recorded, predicted, strict=False)
               for c in range(width)]
    return pd.DataFrame(records, columns=["frame", "channel", "recorded", "predicted"])


def trace_chart(frame: pd.DataFrame, *, title: str, y_title: str) -> Figure:
    """Recorded (solid) against predicted (dashed) per channel, one colour and one legend
    entry per channel (clicking it hides both lines).

    ``frame``: ``frame``, ``channel``, ``recorded``, ``predicted`` (see :func:`trace_frame`).
    """
    channels = list(dict.fromkeys(frame["channel"]))
    data = []
    for i, name in enumerate(channels):
        group = frame[frame["channel"] == name]
        color = PALETTE[i % len(PALETTE)]
        for column, dash in (("recorded", "solid"), ("predicted", "dash")):
            data.append(_trace(
                "scatter", x=group["frame"].tolist(), y=group[column].astype(float).tolist(),
                mode="lines", name=name, legendgroup=name, showlegend=column == "recorded",
                line={"color": color, "width": 2 if column == "recorded" else 1.6, "dash": dash},
                hovertemplate=(f"<b>{_esc(name)}</b> {column}<br>frame %{{x}}: "
                               "%{y:.4f}<extra></extra>"),
            ))
    return _figure(data, title=title, height=360, yaxis={"title": _title(y_title)},
                   margin={"b": 40, "r": 150}, xaxis={"title": _title("frame"), "zeroline": False},
                   legend={"orientation": "v", "x": 1.02, "y": 1, "xanchor": "left",
                           "font": {"size": 11},
                           "title": {"text": "solid: recorded<br>dashed: predicted"}})


def agreement_chart(points: Sequence[Any], *, x_title: str, title: str) -> Figure:
    """Each checkpoint's offline metric (x) against its real-robot HNS (y), labelled by name.

    ``points``: objects with ``name``, ``offline``, ``hns`` and ``success``.
    """
    dots = _trace(
        "scatter", x=[_num(p.offline) for p in points], y=[_num(p.hns) for p in points],
        mode="markers+text", text=[p.name for p in points], textposition="top center",
        customdata=[[_num(p.success)] for p in points], marker={"size": 10, "color": PALETTE[0]},
        hovertemplate="<b>%{text}</b><br>offline %{x:.4f}<br>HNS %{y:.2f}<br>"
                      "success %{customdata[0]:.0%}<extra></extra>")
    return _figure([dots], title=title, height=340, yaxis={"title": _title("real-robot HNS")},
                   xaxis={"title": _title(x_title), "zeroline": False})


def to_json(fig: Figure) -> str:
    """The figure as JSON that is safe inside a ``<script type="application/json">`` (NaN
    written as null, which plotly.js draws as a gap)."""
    return json.dumps(_no_nan(fig), ensure_ascii=False, allow_nan=False,
                      separators=(",", ":")).replace("<", "\\u003c")


# --- helpers ---------------------------------------------------------------------------------


def _trace(kind: str, **attributes: Any) -> dict[str, Any]:
    return {"type": kind, **attributes}


def _title(text: str | None) -> dict[str, str]:
    return {} if text is None else {"text": text}


def _figure(data: list[dict], *, title: str, height: int = 340, yaxis: dict | None = None,
            xaxis: dict | None = None, legend: bool | dict = False,
            margin: dict | None = None) -> Figure:
    """The figure spec with the house layout: fonts, margins, white grid, no template."""
    return {"data": data, "layout": {
        "title": {"text": title, "x": 0, "xanchor": "left", "font": {"size": 15}},
        "font": {"family": FONT, "size": 12, "color": "#1a1f26"}, "height": height,
        "margin": {"l": 56, "r": 16, "t": 44, "b": 56, **(margin or {})},
        "paper_bgcolor": "#ffffff", "plot_bgcolor": "#ffffff", "showlegend": bool(legend),
        "legend": legend if isinstance(legend, dict) else {"orientation": "h", "y": -0.3, "x": 0},
        "hoverlabel": {"font": {"family": FONT}},
        "yaxis": {"gridcolor": "#e6e9ee", "zerolinecolor": "#c9d0d8", **(yaxis or {})},
        "xaxis": {"showgrid": False, "linecolor": "#c9d0d8", **(xaxis or {})},
    }}


def _no_nan(value: Any) -> Any:
    """``value`` with every NaN (float or numpy) replaced by None, numpy scalars as Python's."""
    if isinstance(value, dict):
        return {k: _no_nan(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_no_nan(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and math.isnan(value):
        return None
    return value


def _num(x: Any) -> float | None:
    return None if x is None else float(x)


def _stage_labels(names: Sequence[str]) -> list[str]:
    """Stage numbers, with names when there are few enough to read ("1. Grasp")."""
    if len(names) > 4:
        return [str(i) for i in range(1, len(names) + 1)]
    return [f"{i}. {name}" for i, name in enumerate(names, 1)]


def _error(value: float, low: float, high: float, color: str) -> dict:
    if any(np.isnan(x) for x in (value, low, high)):
        return {"visible": False}
    return {"type": "data", "symmetric": False, "array": [high - value],
            "arrayminus": [value - low], "color": color, "thickness": 2, "width": 8}


def _jitter(n: int, seed: int) -> list[float]:
    return np.random.default_rng(seed).uniform(-0.18, 0.18, n).round(3).tolist()


def _nan(x: Any) -> float:
    return float("nan") if x is None else float(x)


def _f(x: float) -> str:
    return "–" if np.isnan(x) else f"{x:.2f}"


def _esc(text: str) -> str:
    return str(text).replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")

