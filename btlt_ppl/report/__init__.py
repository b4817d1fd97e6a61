"""The edge: the statistical validation report, its build (:mod:`.build`) and its page (:mod:`.html`)."""

from btlt_ppl.report.build import PROFILES, SUITES, ReportError, SuiteOutcome, build_report, summary_table

__all__ = ["PROFILES", "SUITES", "ReportError", "SuiteOutcome", "build_report", "summary_table"]
