"""Pipeline: the jobs a user runs, joining the layers below."""

from droopdesign.pipeline.analyze import Analysis, analyze_file, run_analysis

__all__ = ["Analysis", "analyze_file", "run_analysis"]
