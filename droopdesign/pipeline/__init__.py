"""Pipeline: the jobs a user runs, joining the layers below."""

from droopdesign.pipeline.analyze import Analysis, analyze_file, run_analysis
from droopdesign.pipeline.simulate import SimulationRun, run_simulation, scenario_for
from droopdesign.pipeline.sweep import SweepPlan, SweepRun, load_results, plan_sweep, run_sweep

__all__ = [
    "Analysis",
    "SimulationRun",
    "SweepPlan",
    "SweepRun",
    "analyze_file",
    "load_results",
    "plan_sweep",
    "run_analysis",
    "run_simulation",
    "run_sweep",
    "scenario_for",
]
