"""Report: export of results (JSON, CSV, text, Markdown, figures), written atomically."""

from droopdesign.report.analysis import analysis_dict, analysis_markdown, analysis_text
from droopdesign.report.export import FORMATS, find_runs, write_report
from droopdesign.report.files import dumps, json_safe, write_atomic
from droopdesign.report.simulation import (
    simulation_dict,
    simulation_text,
    timeseries_csv,
    write_simulation,
)

__all__ = [
    "analysis_dict",
    "analysis_markdown",
    "analysis_text",
    "dumps",
    "find_runs",
    "FORMATS",
    "json_safe",
    "simulation_dict",
    "simulation_text",
    "timeseries_csv",
    "write_atomic",
    "write_report",
    "write_simulation",
]
