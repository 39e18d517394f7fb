"""Learning rule boxes from labelled frames, and explaining and checking rules against captures."""

from __future__ import annotations

from gbuftools.fit.learn import FitResult, confusion_scores, fit_rules, score_lines
from gbuftools.fit.sampling import DEFAULT_CHANNELS, DEFAULT_MAX_SAMPLES, parse_class
from gbuftools.fit.writer import rules_text, write_rules

__all__ = ["DEFAULT_CHANNELS", "DEFAULT_MAX_SAMPLES", "FitResult", "confusion_scores", "fit_rules", "parse_class",
           "rules_text", "score_lines", "write_rules"]
