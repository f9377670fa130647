"""Response metrics of a simulated event, as docs/metrics.md defines them (with formulas).

Pure functions on sampled responses. A run is judged after its last event at t_e (the sample
index i_e is the last at or before t_e: the value there is the one just before the event), each
output y settling at y_∞ (its last sample):

- **P and Q** (``<inverter>.p_w``, ``.q_var``), each against a reference step Δ of its quantity
  (`reference_steps`): the commanded step of the event (ΔP0 = the largest |change of P0| of any
  inverter at t_e, ΔQ0 likewise), or, where the event commands none of that quantity (a load
  step, a line trip, a set-point step of the other quantity), the change the model predicts for
  that output, floored at `RATING_FLOOR` of the inverter's rating:

  - **settling time** t_s (s): from t_e to the first sample from which on every sample stays in
    the strict band |y − y_∞| ≤ `SETTLE_BAND`·Δ (no floor); 0 when none leaves it;
  - **overshoot** (% of Δ): the largest excursion past y_∞ in the direction of the output's
    move, 100·max(0, max (y − y_∞)·sign(y_∞ − y(t_e)))/Δ; an output whose net move is within
    the band (|y_∞ − y(t_e)| ≤ `SETTLE_BAND`·Δ: it has no direction) counts its largest
    excursion either way, 100·max |y − y_∞|/Δ;
  - **ISE** (s): ∫_{t_e}^{t_end} ((y − y_∞)/Δ)² dt (trapezoidal rule).

- **frequency** (``<inverter>.f_hz``): peak deviation (mHz) 1000·max_{t ≥ t_e} |f − f(t_e)|;
  RoCoF (Hz/s) max |f(t + T) − f(t)|/T over windows of T = `ROCOF_WINDOW_S` from the first
  event on; settling time into the absolute band |f − f_∞| ≤ `F_BAND_HZ`; nadir and zenith (Hz)
  after the first event.
- **voltage** (``<inverter>.v_ll_v``): peak deviation in % of the nominal,
  100·max_{t ≥ t_e} |V − V(t_e)|/V_nom.

`response_metrics` computes every output's figures; `ResponseMetrics.summary` names the worst
output of each metric (and sums the ISE per quantity).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

#: The metrics' definitions (docs/metrics.md); a record of other definitions is not compared.
METRICS_VERSION = 2
#: P and Q settling band: ± this fraction of the reference step, no floor.
SETTLE_BAND = 0.02
#: A reference step the event does not command (load steps, trips): the predicted change of the
#: output, at least this fraction of the inverter's rating (rating_va, else its |S| at the
#: operating point).
RATING_FLOOR = 0.01
#: Frequency settling band (Hz): ±10 mHz, the accuracy of a class-A frequency measurement
#: (IEC 61000-4-30).
F_BAND_HZ = 0.01
#: RoCoF window (s): the frequency change over this time, as a RoCoF relay measures it (a
#: sample-to-sample difference would read a droop law's set-point jump as a huge RoCoF).
ROCOF_WINDOW_S = 0.1
#: The quantities judged against a reference step, and their summary prefixes.
STEPPED = {"p_w": "p", "q_var": "q"}


def settling_time(
    t: np.ndarray, y: np.ndarray, final: float, tol: float, i_event: int = 0
) -> float:
    """Settling time (s after ``t[i_event]``): from the first sample after which every sample
    stays within ``|y − final| ≤ tol`` (0 when none after `i_event` leaves the band).

    Parameters
    ----------
    t : ndarray
        Sample times (s), increasing.
    y : ndarray
        The response, same length.
    final : float
        The new equilibrium y_∞ (units of y).
    tol : float
        The band half-width (units of y), e.g. `SETTLE_BAND`·Δ.
    i_event : int
        Index of the last sample at or before the event.
    """
    post = np.asarray(y[i_event:], float)
    outside = np.flatnonzero(np.abs(post - final) > tol)
    if outside.size == 0:
        return 0.0
    k = i_event + int(outside[-1]) + 1
    return float(t[min(k, t.size - 1)] - t[i_event])


def overshoot_pct(
    y: np.ndarray, final: float, step: float, i_event: int = 0, band: float = SETTLE_BAND
) -> float:
    """Overshoot (% of `step`, Δ > 0, units of y) past `final` in the direction of the move from
    ``y[i_event]``; for a net move within ``band``·Δ, the largest excursion from `final`
    either way (module docstring)."""
    post = np.asarray(y[i_event:], float)
    move = final - float(y[i_event])
    if abs(move) <= band * step:
        return float(np.max(np.abs(post - final)) / step * 100.0)
    return float(max(0.0, float(np.max((post - final) * np.sign(move)))) / step * 100.0)


def normalized_ise(
    t: np.ndarray, y: np.ndarray, final: float, step: float, i_event: int = 0
) -> float:
    """∫ ((y − final)/step)² dt (s) from ``t[i_event]`` to the end (trapezoidal rule)."""
    e = (np.asarray(y[i_event:], float) - final) / step
    return float(np.trapezoid(e * e, np.asarray(t[i_event:], float)))


def peak_deviation(y: np.ndarray, i_event: int = 0) -> float:
    """max |y − y(t_e)| from `i_event` on (units of y)."""
    post = np.asarray(y[i_event:], float)
    return float(np.max(np.abs(post - post[0])))


def frequency_extremes(f: np.ndarray, i_start: int = 0) -> tuple[float, float]:
    """(nadir, zenith) in Hz: min and max of the frequencies `f` (k, N) from `i_start`."""
    post = np.atleast_2d(np.asarray(f, float))[:, i_start:]
    return float(np.min(post)), float(np.max(post))


def rocof(
    t: np.ndarray, f: np.ndarray, i_start: int = 0, window_s: float = ROCOF_WINDOW_S
) -> float:
    """Largest |f(t + T) − f(t)|/T (Hz/s) of the frequencies `f` (k, N) over windows of T =
    `window_s` (the whole record from `i_start` when it is shorter), on the uniform grid `t`."""
    post = np.atleast_2d(np.asarray(f, float))[:, i_start:]
    tt = np.asarray(t[i_start:], float)
    if tt.size < 2:
        return 0.0
    dt = float(tt[1] - tt[0])
    k = min(max(int(round(window_s / dt)), 1), tt.size - 1)
    return float(np.max(np.abs(post[:, k:] - post[:, :-k])) / (k * dt))


def reference_steps(
    outputs: list[str],
    commanded: dict[str, float],
    predicted_change: dict[str, float],
    ratings: dict[str, float],
) -> dict[str, float]:
    """The reference step Δ of every P and Q output (W, var; module docstring).

    Parameters
    ----------
    outputs : list of str
        Output keys ``<inverter>.<quantity>``; those of `STEPPED` quantities get a step.
    commanded : dict
        Quantity (``p_w``, ``q_var``) → the largest |set-point change| the event commands
        (0 or absent: none).
    predicted_change : dict
        Output → the change the model predicts from t_e to the end (units of the output).
    ratings : dict
        Inverter name → rating (VA).
    """
    out = {}
    for key in outputs:
        name, _, quantity = key.rpartition(".")
        if quantity not in STEPPED:
            continue
        cmd = float(commanded.get(quantity, 0.0))
        floor = RATING_FLOOR * ratings[name]
        out[key] = cmd if cmd > 0 else max(abs(float(predicted_change[key])), floor)
    return out


#: The summary's worst-output figures: (value key, output key, `ResponseMetrics` field, the
#: quantity of the outputs it is taken over (None: all of the field's)).
WORST = (
    ("p_settling_s", "p_settling_output", "settling_time_s", "p_w"),
    ("q_settling_s", "q_settling_output", "settling_time_s", "q_var"),
    ("p_overshoot_pct", "p_overshoot_output", "overshoot_pct", "p_w"),
    ("q_overshoot_pct", "q_overshoot_output", "overshoot_pct", "q_var"),
    ("p_ise_s", "p_ise_output", "ise_s", "p_w"),
    ("q_ise_s", "q_ise_output", "ise_s", "q_var"),
    ("f_peak_mhz", "f_peak_output", "f_peak_mhz", None),
    ("rocof_hz_s", "rocof_output", "rocof_hz_s", None),
    ("f_settling_s", "f_settling_output", "settling_time_s", "f_hz"),
    ("v_deviation_pct", "v_deviation_output", "v_deviation_pct", None),
)


@dataclass(frozen=True)
class ResponseMetrics:
    """Every output's figures of one run (definitions in the module docstring).

    Attributes
    ----------
    settling_time_s : dict
        P, Q (strict 2 % band of the reference step) and f (±`F_BAND_HZ`) outputs: t_s (s).
    overshoot_pct, ise_s : dict
        P and Q outputs: overshoot (% of the reference step), ISE (s).
    steps : dict
        P and Q outputs: the reference step Δ (W, var).
    f_peak_mhz, rocof_hz_s : dict
        f outputs: peak deviation from f(t_e) (mHz), RoCoF over `ROCOF_WINDOW_S` (Hz/s).
    v_deviation_pct : dict
        |V| outputs: peak deviation from V(t_e) (% of nominal).
    f_nadir_hz, f_zenith_hz : float
        Smallest and largest inverter frequency after the first event (Hz).
    f_nominal_hz, v_nominal_v : float
    """

    settling_time_s: dict[str, float]
    overshoot_pct: dict[str, float]
    ise_s: dict[str, float]
    steps: dict[str, float]
    f_peak_mhz: dict[str, float] = field(default_factory=dict)
    rocof_hz_s: dict[str, float] = field(default_factory=dict)
    v_deviation_pct: dict[str, float] = field(default_factory=dict)
    f_nadir_hz: float = float("nan")
    f_zenith_hz: float = float("nan")
    f_nominal_hz: float = float("nan")
    v_nominal_v: float = float("nan")

    def summary(self) -> dict[str, Any]:
        """The worst output of every metric of `WORST`: ``<metric>`` (its value) and
        ``<name>_output`` (its key; None without outputs), the ISE summed per quantity
        (``p_ise_sum_s``, ``q_ise_sum_s``) and the frequency extremes."""
        out: dict[str, Any] = {}
        for key, at, field_name, quantity in WORST:
            values = getattr(self, field_name)
            if quantity is not None:
                values = _of(values, quantity)
            if values:
                k = max(values, key=lambda x: values[x])
                out[key], out[at] = float(values[k]), k
            else:
                out[key], out[at] = 0.0, None
        for prefix, quantity in (("p", "p_w"), ("q", "q_var")):
            out[f"{prefix}_ise_sum_s"] = float(sum(_of(self.ise_s, quantity).values()))
        out["f_nadir_hz"] = self.f_nadir_hz
        out["f_zenith_hz"] = self.f_zenith_hz
        return out

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: the summary (worst outputs), then every output's figures and the
        definitions' constants."""
        outputs: dict[str, dict[str, float]] = {}
        for name, values in (
            ("reference_step", self.steps),
            ("settling_time_s", self.settling_time_s),
            ("overshoot_pct", self.overshoot_pct),
            ("ise_s", self.ise_s),
            ("f_peak_mhz", self.f_peak_mhz),
            ("rocof_hz_s", self.rocof_hz_s),
            ("v_deviation_pct", self.v_deviation_pct),
        ):
            for key, v in values.items():
                outputs.setdefault(key, {})[name] = float(v)
        return {
            **self.summary(),
            "outputs": outputs,
            "definitions": {
                "version": METRICS_VERSION,
                "settle_band": SETTLE_BAND,
                "rating_floor": RATING_FLOOR,
                "f_band_hz": F_BAND_HZ,
                "rocof_window_s": ROCOF_WINDOW_S,
                "f_nominal_hz": self.f_nominal_hz,
                "v_nominal_v": self.v_nominal_v,
            },
        }


def _of(values: dict[str, float], quantity: str) -> dict[str, float]:
    return {k: v for k, v in values.items() if k.rpartition(".")[2] == quantity}


def response_metrics(
    t: np.ndarray,
    outputs: dict[str, np.ndarray],
    *,
    steps: dict[str, float],
    i_event: int,
    i_first: int,
    f_nominal_hz: float,
    v_nominal_v: float,
) -> ResponseMetrics:
    """Every output's metrics (module docstring) of `outputs` (key ↦ samples at `t`).

    Parameters
    ----------
    t : ndarray
        Sample times (s), a uniform grid.
    outputs : dict
        The judged outputs ``<inverter>.<quantity>``: P (``p_w``), Q (``q_var``), f (``f_hz``),
        |V| (``v_ll_v``); any other is ignored.
    steps : dict
        The reference step Δ (> 0) of every P and Q output (`reference_steps`).
    i_event, i_first : int
        Index of the last sample at or before the last and the first event.
    f_nominal_hz, v_nominal_v : float
        Nominal frequency (Hz) and voltage (V, the |V| outputs' unit).
    """
    ts, os_, ise, fpk, rc, dv = {}, {}, {}, {}, {}, {}
    freqs = []
    for k, y in outputs.items():
        quantity = k.rpartition(".")[2]
        final = float(y[-1])
        if quantity in STEPPED:
            ts[k] = settling_time(t, y, final, SETTLE_BAND * steps[k], i_event)
            os_[k] = overshoot_pct(y, final, steps[k], i_event)
            ise[k] = normalized_ise(t, y, final, steps[k], i_event)
        elif quantity == "f_hz":
            ts[k] = settling_time(t, y, final, F_BAND_HZ, i_event)
            fpk[k] = 1e3 * peak_deviation(y, i_event)
            rc[k] = rocof(t, y, i_first)
            freqs.append(np.asarray(y, float))
        elif quantity == "v_ll_v":
            dv[k] = 100.0 * peak_deviation(y, i_event) / v_nominal_v
    nadir, zenith = frequency_extremes(np.array(freqs), i_first) if freqs else (np.nan, np.nan)
    return ResponseMetrics(
        settling_time_s=ts,
        overshoot_pct=os_,
        ise_s=ise,
        steps={k: float(steps[k]) for k in os_},
        f_peak_mhz=fpk,
        rocof_hz_s=rc,
        v_deviation_pct=dv,
        f_nadir_hz=float(nadir),
        f_zenith_hz=float(zenith),
        f_nominal_hz=float(f_nominal_hz),
        v_nominal_v=float(v_nominal_v),
    )
