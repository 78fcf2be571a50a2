"""Benchmark files: the shipped seed benchmark, and errors that name the key at fault."""

from __future__ import annotations

import pytest

import scoring
from scoring import BenchmarkError, parse_benchmark

MINIMAL = """
[benchmark]
name = "lab"

[[tasks]]
slug = "t"
name = "T"

[[tasks.stages]]
name = "A"
weight = 1
levels = ["0", "1", "2", "3"]

[[tasks.criteria]]
name = "success"
min_scores = [3]
"""


def test_seed_benchmark_has_the_papers_tasks_weights_and_criteria(seed_benchmark):
    assert [t.slug for t in seed_benchmark.tasks] == [
        "peg_insertion", "cap_twist", "vase_wipe", "book_flip", "make_hamburger"]
    weights = {t.slug: t.weights for t in seed_benchmark.tasks}
    assert weights["peg_insertion"] == (1, 2)
    assert weights["cap_twist"] == (2, 2)
    assert weights["vase_wipe"] == (1, 2)
    assert weights["book_flip"] == (2, 2)
    assert weights["make_hamburger"] == (2, 2, 1, 1, 2, 2, 1, 1, 1, 1, 2)
    ham = seed_benchmark.task("make_hamburger")
    assert ham.horizon == "long" and ham.criterion_names == ["success", "strict"]
    assert ham.criterion("strict").no_intervention and ham.criterion("strict").min_scores == (1,) * 11
    assert seed_benchmark.task("vase_wipe").criterion("success").min_scores == (3, 3)
    assert seed_benchmark.task("vase_wipe").penalties[0].stage == 1
    assert seed_benchmark.task("peg_insertion").stages[0].levels[3] == "Stable grasp"
    assert all(len(s.levels) == 4 for t in seed_benchmark.tasks for s in t.stages)


def test_seed_benchmark_policies_and_ablations(seed_benchmark):
    assert [p.name for p in seed_benchmark.policies] == [
        "DP", "ACT", "HATO", "ACT w/T", "ViTacFormer", "ViTacFormer w/o CrossAttention",
        "ViTacFormer w/o AutoRegressive", "ViTacFormer w/o Two-Stage"]
    assert seed_benchmark.policy("ViTacFormer").role == "ours"
    assert [p.name for p in seed_benchmark.ablations_of("ViTacFormer")] == [
        "ViTacFormer w/o CrossAttention", "ViTacFormer w/o AutoRegressive",
        "ViTacFormer w/o Two-Stage"]
    assert not seed_benchmark.policy("ACT").uses_touch and seed_benchmark.policy("ACT w/T").uses_touch


def test_fingerprint_changes_with_numbers_not_with_level_texts():
    base = parse_benchmark(MINIMAL).task("t").fingerprint
    assert parse_benchmark(MINIMAL.replace('"3"]', '"three"]')).task("t").fingerprint == base
    assert parse_benchmark(MINIMAL.replace("weight = 1", "weight = 2")).task("t").fingerprint != base
    assert parse_benchmark(MINIMAL.replace("[3]", "[2]")).task("t").fingerprint != base


@pytest.mark.parametrize(("change", "key", "words"), [
    (("weight = 1", "weight = 0"), "tasks[0].stages[0].weight", "> 0"),
    (("weight = 1", "weight = -2"), "tasks[0].stages[0].weight", "> 0"),
    (('levels = ["0", "1", "2", "3"]', 'levels = ["0", "1", "2"]'), "tasks[0].stages[0].levels", "4 level"),
    (("min_scores = [3]", "min_scores = [3, 2]"), "tasks[0].criteria[0].min_scores", "list of 1"),
    (("min_scores = [3]", "min_scores = [4]"), "tasks[0].criteria[0].min_scores[0]", "0 to 3"),
    (('slug = "t"', 'slug = "Bad Slug"'), "tasks[0].slug", "not a slug"),
    (('name = "T"', 'name = "T"\nhorizon = "medium"'), "tasks[0].horizon", "short"),
    (('name = "success"', 'name = "success"\nno_intervention = "yes"'),
     "tasks[0].criteria[0].no_intervention", "true or false"),
    (("[benchmark]", "[bench]"), "benchmark", "missing"),
])
def test_bad_benchmark_names_the_key(change, key, words):
    with pytest.raises(BenchmarkError) as err:
        parse_benchmark(MINIMAL.replace(*change), source="lab.toml")
    assert err.value.key == key
    assert words in str(err.value) and "lab.toml" in str(err.value)


def test_duplicate_task_and_unknown_ablation_target():
    with pytest.raises(BenchmarkError, match=r"tasks\[1\]\.slug: duplicate slug 't'"):
        parse_benchmark(MINIMAL + MINIMAL.split("\n", 4)[-1].replace("[benchmark]", ""))
    bad = MINIMAL + '\n[[policies]]\nname = "X"\nrole = "ablation"\nablation_of = "Nope"\n'
    with pytest.raises(BenchmarkError, match=r"policies\[0\]\.ablation_of"):
        parse_benchmark(bad)


def test_not_toml_and_unknown_builtin():
    with pytest.raises(BenchmarkError, match="not valid TOML"):
        parse_benchmark("[seed_benchmark\nname=")
    with pytest.raises(BenchmarkError, match="no built-in benchmark"):
        scoring.load_benchmark("nonexistent_benchmark")
