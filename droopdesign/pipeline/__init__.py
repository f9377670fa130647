"""Pipeline: the jobs a user runs, joining the layers below."""

from droopdesign.pipeline.analyze import Analysis, analyze_file, run_analysis
from droopdesign.pipeline.simulate import SimulationRun, run_simulation, scenario_for

__all__ = [
    "Analysis",
    "SimulationRun",
    "analyze_file",
    "run_analysis",
    "run_simulation",
    "scenario_for",
]
