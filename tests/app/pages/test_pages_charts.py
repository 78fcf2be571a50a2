"""Charts draw the numbers they are given (from the scoring library) and nothing else; each
builder's spec is a valid plotly figure (``plotly.graph_objects.Figure`` validates every
attribute and raises on one plotly.js does not know)."""

from __future__ import annotations

import json

import pandas as pd
import plotly.graph_objects as go
import pytest

import scoring
from app.web import charts


@pytest.fixture(scope="module")
def board():
    bench = scoring.load_benchmark(scoring.DEFAULT_BENCHMARK)
    from importlib import resources

    text = resources.files("scoring").joinpath("data/vitacformer_trials.csv").read_text()
    trials = scoring.read_trials_csv(text, bench)
    return scoring.leaderboard(trials, task="peg_insertion")


def test_hns_chart_error_bars_are_the_tables_intervals(board):
    frame = charts.leaderboard_frame(board.rows, "success")
    fig = go.Figure(charts.hns_chart(frame))
    means = [t for t in fig.data if t.error_y and t.error_y.array is not None]
    assert [t.name for t in means] == list(frame["policy"])
    for trace, row in zip(means, board.rows, strict=True):
        assert trace.y[0] == pytest.approx(row["hns"])
        assert trace.y[0] + trace.error_y.array[0] == pytest.approx(row["hns_ci_high"])
        assert trace.y[0] - trace.error_y.arrayminus[0] == pytest.approx(row["hns_ci_low"])


def test_stage_heatmap_is_policies_by_stages(board):
    frame = charts.leaderboard_frame(board.rows, "success")
    fig = go.Figure(charts.stage_heatmap(frame, ["Grasp", "Insertion"]))
    heat = fig.data[0]
    assert list(heat.y) == list(frame["policy"]) and list(heat.x) == ["1. Grasp", "2. Insertion"]
    assert [list(r) for r in heat.z] == [r["stage_means"] for r in board.rows]


def test_funnel_and_ablation_charts_plot_the_given_shares():
    funnel = pd.DataFrame({"policy": ["A", "A", "B", "B"], "stage": [1, 2, 1, 2],
                           "name": ["x", "y", "x", "y"], "share": [1.0, 0.5, 0.8, 0.2],
                           "k": [10, 5, 8, 2], "n": [10, 10, 10, 10]})
    fig = go.Figure(charts.funnel_chart(funnel))
    assert [list(t.y) for t in fig.data] == [[1.0, 0.5], [0.8, 0.2]]
    abl = pd.DataFrame({"task": ["t", "t"], "policy": ["Ref", "Abl"], "rate": [0.9, 0.5],
                        "rate_ci_low": [0.6, 0.2], "rate_ci_high": [1.0, 0.8], "k": [9, 5],
                        "n": [10, 10]})
    fig = go.Figure(charts.ablation_chart(abl, {"t": "Task"}))
    assert [t.name for t in fig.data] == ["Ref", "Abl"]
    assert fig.data[1].error_y.arrayminus[0] == pytest.approx(0.3)


def test_chart_json_is_safe_inside_a_script_tag():
    frame = pd.DataFrame({"policy": ["</script><b>x"], "role": ["baseline"], "n": [1],
                          "hns": [0.5], "hns_ci_low": [0.5], "hns_ci_high": [0.5],
                          "hns_values": [[0.5]], "stage_means": [[1.5]], "rate": [1.0],
                          "rate_ci_low": [0.2], "rate_ci_high": [1.0]})
    text = charts.to_json(charts.hns_chart(frame))
    assert "<" not in text
    spec = json.loads(text)
    assert spec["data"][-1]["name"] == "</script><b>x"
    assert len(json.dumps(spec["layout"])) < 2000  # no default template shipped per chart


def test_every_chart_is_a_valid_plotly_figure_and_nan_is_a_gap():
    """The specs the pages embed: plotly's own validator accepts each, and a missing number
    (NaN) is written as null (JSON has no NaN; plotly.js leaves a gap)."""
    from types import SimpleNamespace

    frame = pd.DataFrame({"policy": ["A", "B"], "role": ["baseline"] * 2, "n": [3, 0],
                          "hns": [0.5, float("nan")], "hns_ci_low": [0.4, float("nan")],
                          "hns_ci_high": [0.6, float("nan")], "hns_values": [[0.5, 0.4], []],
                          "stage_means": [[1.5, float("nan")], [1.0, 2.0]], "rate": [1.0, 0.5],
                          "rate_ci_low": [0.2, 0.1], "rate_ci_high": [1.0, 0.9]})
    traces = charts.trace_frame({"episode": 0, "frame": [0, 1], "action": {
        "recorded": [[0.1, 0.2], [0.3, 0.4]], "predicted": [[0.1, 0.25], [0.2, 0.5]]}}, "action")
    points = [SimpleNamespace(name=f"c{i}", offline=0.1 * i, hns=0.2 * i, success=0.5)
              for i in range(3)]
    specs = [charts.hns_chart(frame), charts.stage_heatmap(frame, ["a", "b"]),
             charts.win_rate_heatmap(["A", "B"], [[None, 0.25], [0.75, None]]),
             charts.trace_chart(traces, title="t", y_title="y"),
             charts.agreement_chart(points, x_title="offline", title="t")]
    for spec in specs:
        text = charts.to_json(spec)
        assert "NaN" not in text
        go.Figure(json.loads(text))  # raises on an attribute plotly.js does not have
    heat = json.loads(charts.to_json(specs[1]))["data"][0]
    assert heat["z"][0] == [1.5, None] and heat["text"][0] == ["1.5", "–"]
