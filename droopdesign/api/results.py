"""The API's results: an analysis, a design, a simulation run, a sweep.

Each wraps the pipeline's own result (``.raw``) and gives DataFrames (``.eigenvalues``,
``.margins``, ``.participation``, ``.timeseries``), figures (``.plot()``), the record the
command line writes (``.record``) and ``.save(folder)``, which writes what the command writes
(by the report layer's writers, with the folder's ``run.json``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from droopdesign.api.case import Case
from droopdesign.api.frames import (
    eigenvalue_frame,
    margin_frame,
    participation_frame,
    timeseries_frame,
)


def _verdict(stable: bool) -> str:
    return "stable" if stable else "UNSTABLE"


@dataclass(frozen=True, repr=False)
class Analysis:
    """What ``droopdesign analyze`` computes, for Python.

    Attributes
    ----------
    case : Case
    raw : droopdesign.pipeline.Analysis
        The pipeline's analysis (every level's model, A, modes and sensitivities).
    """

    case: Case
    raw: Any

    @property
    def level(self) -> str:
        """The configured level (``[model] fidelity``): what the properties below are of."""
        return self.raw.fidelity

    @property
    def levels(self) -> tuple[str, ...]:
        """The computed levels."""
        return tuple(self.raw.levels)

    @property
    def eigenvalues(self) -> Any:
        """Every computed mode of every level (a DataFrame; `droopdesign.api.frames.
        eigenvalue_frame`): filter with ``df[df.level == an.level]``."""
        return eigenvalue_frame({k: v.modes for k, v in self.raw.levels.items()})

    @property
    def margins(self) -> Any:
        """Per level: the counted modes' minimum damping and decay rate (1/s), the same over
        every mode, stable (a DataFrame indexed by level)."""
        return margin_frame({k: v.modes for k, v in self.raw.levels.items()})

    @property
    def stable(self) -> bool:
        """Whether every mode of the configured level decays."""
        return bool(self.raw.primary.modes.decay_rate > 0)

    @property
    def participation(self) -> Any:
        """The configured level's participation factors (states × modes, a DataFrame)."""
        return participation_frame(self.raw.primary.modes)

    @property
    def a(self) -> np.ndarray:
        """The configured level's A (1/s, in its states ``an.states``)."""
        return np.asarray(self.raw.primary.a)

    @property
    def states(self) -> tuple[str, ...]:
        """The configured level's state names."""
        return tuple(self.raw.primary.model.state_names)

    @property
    def record(self) -> dict[str, Any]:
        """The ``analysis.json`` record (as the command writes it)."""
        from droopdesign.report import analysis_dict

        return analysis_dict(self.raw)

    def to_statespace(self, level: str | None = None) -> Any:
        """The level's (default: the configured one) linear model as a python-control
        `StateSpace`: inputs the set-points ``p0_w@DG1``, ``q0_var@DG1`` (W, var), outputs
        ``p_w@DG1``, ``q_var@DG1``, ``omega_rad_s@DG1``, ``e_v@DG1`` (deviations: W, var,
        rad/s, V line-to-line rms); `droopdesign.api.statespace`."""
        from droopdesign.api.statespace import to_statespace

        name = level or self.level
        inverters = tuple(i.name for i in self.case.config.inverters)
        config = self.case.config
        return to_statespace(
            self.raw.level(name), inverters, f"{self.case.stem}_{name}", config.setpoint
        )

    def plot(self) -> list[Any]:
        """[the eigenvalues of every computed level in the complex plane] (Figures)."""
        from droopdesign.api.plots import eigenvalue_figure

        markers = ("x", "o", "+", "s", "^")
        sets = [
            (lv, self.raw.level(lv).modes, markers[k % len(markers)])
            for k, lv in enumerate(self.levels)
        ]
        return [eigenvalue_figure(sets, f"{self.case.name}: eigenvalues")]

    def save(self, folder: str | Path, *, full: bool = False) -> list[Path]:
        """Write what ``droopdesign analyze --out FOLDER`` writes (analysis.json,
        analysis.md, run.json; `full`: every array in the record); returns the paths."""
        from droopdesign.report import analysis_markdown
        from droopdesign.report.analysis import write_analysis
        from droopdesign.report.files import write_atomic
        from droopdesign.report.run_folder import finish_run, run_in

        out = Path(folder)
        with run_in(out, "analyze") as run:
            paths, _ = write_analysis(self.raw, out, full=full)
            paths.append(write_atomic(out / "analysis.md", analysis_markdown(self.raw)))
            return [*paths, finish_run(run, paths)]

    def __repr__(self) -> str:
        m = self.raw.primary.modes
        zeta, decay = m.margins()
        trust = self.raw.trust
        said = "" if trust is None else f"; quasi-static model trusted: {trust.trusted}"
        return (
            f"<Analysis {self.case.name!r}: {self.level} {_verdict(self.stable)}, counted modes "
            f"min damping {zeta:.4g}, decay rate {decay:.4g} 1/s (all modes {m.decay_rate:.4g}); "
            f"{len(self.levels)} levels{said}>"
        )


@dataclass(frozen=True, repr=False)
class Run:
    """A simulated scenario and its verdict (``droopdesign simulate``).

    Attributes
    ----------
    case : Case
    raw : droopdesign.pipeline.SimulationRun
    """

    case: Case
    raw: Any

    @property
    def passed(self) -> bool:
        """The verdict: pass."""
        return bool(self.raw.verdict.passed)

    @property
    def reasons(self) -> tuple[str, ...]:
        """Why it failed (empty for a pass)."""
        return tuple(self.raw.verdict.reasons)

    @property
    def timeseries(self) -> Any:
        """Every output (``DG1.p_w`` W, ``DG1.q_var`` var, ``DG1.v_ll_v`` V, ``DG1.f_hz`` Hz,
        …) as a DataFrame indexed by ``t_s`` (s)."""
        return timeseries_frame(self.raw.result.t_s, self.raw.result.outputs)

    @property
    def metrics(self) -> dict[str, Any] | None:
        """The response metrics' summary (settling, overshoot, ISE, frequency extremes)."""
        m = self.raw.verdict.metrics
        return None if m is None else m.summary()

    @property
    def eigenvalues(self) -> Any:
        """The eigenvalues of the A the verdict judged the run against (a DataFrame: re 1/s,
        im rad/s, level)."""
        import pandas as pd

        lam = np.asarray(self.raw.verdict.model_eigenvalues, complex)
        level = [self.raw.verdict.model_level] * lam.size
        return pd.DataFrame({"level": level, "re": lam.real, "im": lam.imag})

    @property
    def record(self) -> dict[str, Any]:
        """The ``verdict.json`` record."""
        from droopdesign.report import simulation_dict

        return simulation_dict(self.raw)

    def plot(self) -> list[Any]:
        """[P, Q, |E| and f of every inverter over time] (Figures)."""
        from droopdesign.api.plots import timeseries_figure

        inverters = list(self.raw.system.network.inverter_names)
        title = f"{self.case.name}: {self.raw.result.backend}, {'PASS' if self.passed else 'FAIL'}"
        return [timeseries_figure([("", self.raw.result, "-")], inverters, title)]

    def save(self, folder: str | Path) -> list[Path]:
        """Write what ``droopdesign simulate --out FOLDER`` writes (timeseries.csv,
        verdict.json, the figures, run.json); returns the paths."""
        from droopdesign.report import write_simulation
        from droopdesign.report.run_folder import finish_run, run_in

        out = Path(folder)
        with run_in(out, "simulate") as run:
            paths = write_simulation(self.raw, out)
            return [*paths, finish_run(run, paths)]

    def __repr__(self) -> str:
        res = self.raw.result
        why = f": {self.reasons[0]}" if self.reasons else ""
        return (
            f"<Run {self.case.name!r}: {res.backend} to t = {res.t_s[-1]:g} s, "
            f"{'PASS' if self.passed else 'FAIL'}{why}>"
        )


@dataclass(frozen=True, repr=False)
class Design:
    """A finished design (``droopdesign design``).

    Attributes
    ----------
    case : Case
        The case designed (its gains are the *before*).
    raw : droopdesign.pipeline.design.DesignRun
    """

    case: Case
    raw: Any

    @property
    def passed(self) -> bool:
        """A validated design (status ``success``)."""
        return bool(self.raw.passed)

    @property
    def status(self) -> str:
        return str(self.raw.status)

    @property
    def reasons(self) -> tuple[str, ...]:
        return tuple(self.raw.reasons)

    @property
    def gains(self) -> Any:
        """The designed gains per inverter (a DataFrame: ``kp_rad_s_per_w``,
        ``kv_v_per_var``, ``wf_rad_s`` and, where designed, ``rv_ohm``, ``lv_h``)."""
        import pandas as pd

        cols = ("kp_rad_s_per_w", "kv_v_per_var", "wf_rad_s", "rv_ohm", "lv_h")
        g = np.asarray(self.raw.gains)
        names = [i.name for i in self.case.config.inverters]
        frame = pd.DataFrame({cols[k]: g[k] for k in range(g.shape[0])}, index=names)
        frame.index.name = "inverter"
        return frame

    @property
    def before(self) -> Analysis:
        """The analysis at the case's gains (recomputed from scratch)."""
        return Analysis(self.case, self.raw.before)

    @property
    def after(self) -> Analysis:
        """The analysis at the designed gains (recomputed from scratch)."""
        return Analysis(self._designed(), self.raw.after)

    def _designed(self) -> Case:
        """The designed case (`config`), or, for a case without TOML text, its config alone."""
        if self.case.text is None:
            return Case(self.raw.designed, None, self.case.source)
        return self.config

    @property
    def eigenvalues(self) -> Any:
        """The designed gains' modes (`Analysis.eigenvalues` of `after`)."""
        return self.after.eigenvalues

    @property
    def margins(self) -> Any:
        """Per level, before and after (a DataFrame with a ``when`` column)."""
        import pandas as pd

        parts = []
        for when, an in (("before", self.before), ("after", self.after)):
            m = an.margins
            m.insert(0, "when", when)
            parts.append(m)
        return pd.concat(parts)

    @property
    def participation(self) -> Any:
        return self.after.participation

    @property
    def validations(self) -> dict[str, Run]:
        """The validation runs by label (``phasor``, ``emt``, ``emt_epll``)."""
        labels = self.raw.validation_labels or [v.scenario.backend for v in self.raw.validations]
        designed = self._designed()
        return {lb: Run(designed, v) for lb, v in zip(labels, self.raw.validations, strict=True)}

    @property
    def config(self) -> Case:
        """The designed case: the case's TOML text with the designed values in every
        inverter's table (comments kept; what ``design --write-config`` writes), read again."""
        from droopdesign.api.case import _from_text
        from droopdesign.report.designed_config import designed_config_text

        text = designed_config_text(self.raw, self.case._text("Design.config"))
        return _from_text(text, self.case.source)

    def write_config(self, path: str | Path) -> Path:
        """Write `config`'s text to `path` (a new file); returns it."""
        return self.config.save(path)

    def to_statespace(self, level: str | None = None) -> Any:
        """The designed gains' linear model (`Analysis.to_statespace` of `after`)."""
        return self.after.to_statespace(level)

    @property
    def record(self) -> dict[str, Any]:
        """The ``design.json`` record."""
        from droopdesign.report.design import design_dict

        return design_dict(self.raw)

    def plot(self) -> list[Any]:
        """[the eigenvalues before/after at the design's level, the validation that the
        before/after figures show, before dashed and after solid] (Figures)."""
        from droopdesign.api.plots import eigenvalue_figure, timeseries_figure
        from droopdesign.report.response import figure_label

        level = self.raw.spec.fidelity
        share = self.raw.spec.min_share
        sets = [
            ("before", self.raw.before.level(level).modes, "o"),
            ("after", self.raw.after.level(level).modes, "x"),
        ]
        figs = [eigenvalue_figure(sets, f"{self.case.name}: eigenvalues ({level})", share)]
        label = figure_label(self.raw)
        pairs = zip(
            self.raw.validation_labels,
            self.raw.validations_before,
            self.raw.validations,
            strict=False,
        )
        for lb, before, after in pairs:
            if lb == label:
                runs = [("before", before.result, "--"), ("after", after.result, "-")]
                names = [i.name for i in self.case.config.inverters]
                figs.append(timeseries_figure(runs, names, f"{self.case.name}: {lb} validation"))
        return figs

    def save(self, folder: str | Path) -> list[Path]:
        """Write what ``droopdesign design --out FOLDER`` writes (design.json, figures, the
        validation runs, run.json); returns the paths."""
        from droopdesign.report.design import write_design
        from droopdesign.report.run_folder import finish_run, run_in

        out = Path(folder)
        with run_in(out, "design") as run:
            paths = write_design(self.raw, out)
            return [*paths, finish_run(run, paths)]

    def __repr__(self) -> str:
        g = self.gains
        shown = ", ".join(f"{c} {g[c].min():.4g}…{g[c].max():.4g}" for c in g.columns)
        why = f": {self.reasons[0]}" if self.reasons else ""
        return (
            f"<Design {self.case.name!r}: {self.status}{why}; {self.raw.spec.objective} by "
            f"{self.raw.spec.method} at {self.raw.spec.fidelity}; {shown}>"
        )


@dataclass(frozen=True, repr=False)
class Sweep:
    """A finished sweep (``droopdesign sweep``).

    Attributes
    ----------
    case : Case
    raw : droopdesign.pipeline.SweepRun
    summary : dict
        The ``summary.json`` record.
    """

    case: Case
    raw: Any
    summary: dict[str, Any]

    @property
    def out(self) -> Path:
        """The folder holding the sweep (chunks, manifest.json, summary.json)."""
        return Path(self.raw.out)

    def results(self, columns: list[str] | None = None) -> Any:
        """The points' results (a DataFrame; the columns of `droopdesign.pipeline.sweep`)."""
        from droopdesign.pipeline import load_results

        return load_results(self.raw.plan, self.out, columns).to_pandas()

    def plot(self) -> list[Any]:
        """[the decay rate (1/s) over the first one or two axes] (Figures)."""
        from droopdesign.report.figures import fixed_layout, new_figure

        axes = [a.name for a in self.raw.plan.file_axes][:2]
        t = self.results(["point", *axes, "decay_rate"])
        fig, ax = new_figure((7, 5))
        if len(axes) == 1:
            ax.plot(t[axes[0]], t["decay_rate"], ".", ms=3)
            ax.set_ylabel("decay rate (1/s)")
        else:
            sc = ax.scatter(t[axes[0]], t[axes[1]], c=t["decay_rate"], s=4, cmap="RdYlGn")
            fig.colorbar(sc, ax=ax, label="decay rate (1/s)")
            ax.set_ylabel(axes[1])
        ax.set_xlabel(axes[0])
        ax.set_title(f"{self.case.name}: sweep")
        fixed_layout(fig, title_lines=1, right=1.2)
        return [fig]

    def __repr__(self) -> str:
        s = self.summary
        return (
            f"<Sweep {self.case.name!r}: {s.get('stored_points')} of {s.get('total_points')} "
            f"points, stable fraction {s.get('stable_fraction')}; in {self.out}>"
        )
