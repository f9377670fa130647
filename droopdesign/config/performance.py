"""The ``[design.performance]`` table: limits on the simulated response of a validation run.

Each limit is optional; a validation run whose response metrics
(`droopdesign.validate.metrics`) break one fails, naming the metric and the limit. These
limits are checked separately from the verdict's agreement with A.

Example::

    [design]
    performance = { settling_time_s = 0.15, overshoot_pct = 100.0, f_nadir_hz = 59.9 }
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from droopdesign import names
from droopdesign.config.reader import TableReader


@dataclass(frozen=True)
class PerformanceSpec:
    """Response limits (None: not limited).

    Attributes
    ----------
    settling_time_s : float or None
        Largest 2 % settling time of any moving output after the last event (s).
    overshoot_pct : float or None
        Largest overshoot of any moving output (% of its step).
    ise_s : float or None
        Largest summed normalized ISE over the moving outputs (s).
    f_nadir_hz, f_zenith_hz : float or None
        Lowest / highest inverter frequency allowed after the first event (Hz).
    rocof_hz_s : float or None
        Largest |df/dt| allowed (Hz/s).
    """

    settling_time_s: float | None = None
    overshoot_pct: float | None = None
    ise_s: float | None = None
    f_nadir_hz: float | None = None
    f_zenith_hz: float | None = None
    rocof_hz_s: float | None = None


#: (metric summary key, limit field, "max" or "min", unit) of every limit.
LIMITS = (
    ("worst_settling_time_s", "settling_time_s", "max", "s"),
    ("max_overshoot_pct", "overshoot_pct", "max", "%"),
    ("ise_sum_s", "ise_s", "max", "s"),
    ("f_nadir_hz", "f_nadir_hz", "min", "Hz"),
    ("f_zenith_hz", "f_zenith_hz", "max", "Hz"),
    ("rocof_max_hz_s", "rocof_hz_s", "max", "Hz/s"),
)


def parse_performance(parent: TableReader) -> PerformanceSpec | None:
    """The ``performance`` sub-table of `parent` (``[design]``); None when absent."""
    r = parent.table("performance", required=False)
    if r is None:
        return None
    spec = PerformanceSpec(
        settling_time_s=r.number("settling_time_s", default=None, gt=0.0),
        overshoot_pct=r.number("overshoot_pct", default=None, ge=0.0),
        ise_s=r.number("ise_s", default=None, gt=0.0),
        f_nadir_hz=r.number("f_nadir_hz", default=None, gt=0.0),
        f_zenith_hz=r.number("f_zenith_hz", default=None, gt=0.0),
        rocof_hz_s=r.number("rocof_hz_s", default=None, gt=0.0),
    )
    r.finish()
    if (
        spec.f_nadir_hz is not None
        and spec.f_zenith_hz is not None
        and not spec.f_nadir_hz < spec.f_zenith_hz
    ):
        raise r.error("f_zenith_hz", f"must be > f_nadir_hz ({spec.f_nadir_hz:g})")
    return spec


#: Default simulation budget of a ``response`` design's time-domain search.
RESPONSE_EVALUATIONS = 40


def parse_response(r: TableReader, objective: str) -> dict[str, Any]:
    """``response_surrogate`` and ``response_evaluations`` of ``[design]`` (``objective =
    "response"`` only): the eigenvalue objective the method solves first, and the most
    simulations of the time-domain search that follows."""
    if names.objective_info(objective).form != names.TIME_DOMAIN_FORM:
        for k in ("response_surrogate", "response_evaluations"):
            if r.contains(k):
                raise r.error(k, "only used with objective = 'response'")
    surrogate = r.choice("response_surrogate", names.RESPONSE_SURROGATES, default="max_region")
    raw = r.value("response_evaluations", RESPONSE_EVALUATIONS)
    if isinstance(raw, bool) or not isinstance(raw, int) or not 2 <= raw <= 10_000:
        raise r.error("response_evaluations", f"must be an integer 2 to 10000, got {raw!r}")
    return {"response_surrogate": surrogate, "response_evaluations": raw}
