"""vitaceval's scoring library: rubrics, HNS, success criteria, statistics, tables, exports."""
