"""Report: export of results (JSON, text, Markdown), written atomically."""

from droopdesign.report.analysis import analysis_dict, analysis_markdown, analysis_text
from droopdesign.report.files import dumps, json_safe, write_atomic

__all__ = [
    "analysis_dict",
    "analysis_markdown",
    "analysis_text",
    "dumps",
    "json_safe",
    "write_atomic",
]
