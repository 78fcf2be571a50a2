"""vitaceval's scoring library: rubrics, HNS, success criteria, statistics, tables, exports.

Pure and deterministic: it imports only the standard library, numpy, pandas, scipy and
statsmodels, works on plain data, and takes every random seed explicitly.
"""

from ._agreement import RankAgreement, rank_agreement
from ._audit import AuditFinding, PublishedTable, audit_tables, load_paper_tables
from ._benchmarks import (
    BUILTIN_BENCHMARKS,
    DEFAULT_BENCHMARK,
    benchmark_from_dict,
    load_benchmark,
    parse_benchmark,
)
from ._comparison import ComparisonRule
from ._errors import (
    BenchmarkError,
    Problem,
    ScoringError,
    TrialDataError,
    UnknownNameError,
)
from ._export import HIGHLIGHTS, ExportOptions, latex_escape
from ._histogram import histogram
from ._registry import (
    FORMAT_SPECS,
    FORMATS,
    TABLE_SPECS,
    TABLES,
    FormatSpec,
    TableSpec,
    build_table,
    export,
    format_for_extension,
    format_spec,
    table_spec,
)
from ._rubric import MAX_SCORE, Benchmark, Criterion, Penalty, Policy, Stage, Task
from ._scores import CellSummary, Rate, stage_funnel, summarize, trial_results
from ._snapshots import (
    cell_numbers,
    combined_fingerprint,
    compare_numbers,
    compare_trials,
    stamp_snapshot,
)
from ._stats import (
    PowerResult,
    bootstrap_diff_ci,
    bootstrap_mean_ci,
    clopper_pearson_interval,
    compare_rates,
    equivalence_pvalue,
    exact_test_pvalue,
    holm_adjust,
    mean_diff_interval,
    mean_interval,
    newcombe_diff_ci,
    power_exact,
    rate_diff_interval,
    sample_size,
    wilson_interval,
)
from ._tables import (
    Table,
    ablation,
    leaderboard,
    long_horizon,
    success_matrix,
    task_detail,
)
from ._trials import TaskScores, TrialSet, read_trials_csv

__all__ = [
    "BUILTIN_BENCHMARKS",
    "DEFAULT_BENCHMARK",
    "FORMATS",
    "FORMAT_SPECS",
    "HIGHLIGHTS",
    "MAX_SCORE",
    "TABLES",
    "TABLE_SPECS",
    "AuditFinding",
    "Benchmark",
    "BenchmarkError",
    "CellSummary",
    "ComparisonRule",
    "Criterion",
    "ExportOptions",
    "FormatSpec",
    "Penalty",
    "Policy",
    "PowerResult",
    "Problem",
    "PublishedTable",
    "RankAgreement",
    "Rate",
    "ScoringError",
    "Stage",
    "Table",
    "TableSpec",
    "Task",
    "TaskScores",
    "TrialDataError",
    "TrialSet",
    "UnknownNameError",
    "ablation",
    "audit_tables",
    "benchmark_from_dict",
    "bootstrap_diff_ci",
    "bootstrap_mean_ci",
    "build_table",
    "cell_numbers",
    "clopper_pearson_interval",
    "combined_fingerprint",
    "compare_numbers",
    "compare_rates",
    "compare_trials",
    "equivalence_pvalue",
    "exact_test_pvalue",
    "export",
    "format_for_extension",
    "format_spec",
    "histogram",
    "holm_adjust",
    "latex_escape",
    "leaderboard",
    "load_benchmark",
    "load_paper_tables",
    "long_horizon",
    "mean_diff_interval",
    "mean_interval",
    "newcombe_diff_ci",
    "parse_benchmark",
    "power_exact",
    "rank_agreement",
    "rate_diff_interval",
    "read_trials_csv",
    "sample_size",
    "stage_funnel",
    "stamp_snapshot",
    "success_matrix",
    "summarize",
    "table_spec",
    "task_detail",
    "trial_results",
    "wilson_interval",
]
