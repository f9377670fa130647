"""The ``[design.performance]`` table: limits on the simulated response of a validation run.

Each limit is optional; a validation run whose response metrics
(`droopdesign.validate.metrics`, docs/metrics.md) break one fails, naming the metric, the
output it is worst at and the limit. These limits are checked separately from the verdict's
agreement with A.

Example::

    [design]
    performance = { settling_time_s = 0.15, overshoot_pct = 50.0, f_peak_mhz = 150.0 }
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
        Largest settling time of any P or Q output into its strict 2 % band after the last
        event (s).
    overshoot_pct : float or None
        Largest overshoot of any P or Q output (% of the event's commanded step).
    ise_s : float or None
        Largest ISE summed over the P outputs, and over the Q outputs (s).
    f_peak_mhz : float or None
        Largest peak frequency deviation of any inverter after the last event (mHz).
    f_settling_s : float or None
        Largest settling time of any inverter frequency into ±10 mHz (s).
    f_nadir_hz, f_zenith_hz : float or None
        Lowest / highest inverter frequency allowed after the first event (Hz).
    rocof_hz_s : float or None
        Largest RoCoF over a 100 ms window (Hz/s).
    v_deviation_pct : float or None
        Largest peak voltage deviation of any inverter (% of nominal).
    """

    settling_time_s: float | None = None
    overshoot_pct: float | None = None
    ise_s: float | None = None
    f_peak_mhz: float | None = None
    f_settling_s: float | None = None
    f_nadir_hz: float | None = None
    f_zenith_hz: float | None = None
    rocof_hz_s: float | None = None
    v_deviation_pct: float | None = None


#: (limit field, the metric summary keys it limits, "max" or "min", unit) of every limit.
LIMITS = (
    ("settling_time_s", ("p_settling_s", "q_settling_s"), "max", "s"),
    ("overshoot_pct", ("p_overshoot_pct", "q_overshoot_pct"), "max", "%"),
    ("ise_s", ("p_ise_sum_s", "q_ise_sum_s"), "max", "s"),
    ("f_peak_mhz", ("f_peak_mhz",), "max", "mHz"),
    ("f_settling_s", ("f_settling_s",), "max", "s"),
    ("f_nadir_hz", ("f_nadir_hz",), "min", "Hz"),
    ("f_zenith_hz", ("f_zenith_hz",), "max", "Hz"),
    ("rocof_hz_s", ("rocof_hz_s",), "max", "Hz/s"),
    ("v_deviation_pct", ("v_deviation_pct",), "max", "%"),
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
        f_peak_mhz=r.number("f_peak_mhz", default=None, gt=0.0),
        f_settling_s=r.number("f_settling_s", default=None, gt=0.0),
        f_nadir_hz=r.number("f_nadir_hz", default=None, gt=0.0),
        f_zenith_hz=r.number("f_zenith_hz", default=None, gt=0.0),
        rocof_hz_s=r.number("rocof_hz_s", default=None, gt=0.0),
        v_deviation_pct=r.number("v_deviation_pct", default=None, gt=0.0),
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
