"""The real inverter's tables of one ``[[inverters]]`` entry: its LC filter and inner loops.

``[inverters.filter]`` and ``[inverters.control]`` come together (one without the other is an
error). An inverter without them is the ideal voltage source behind its droop law that every
level has modelled so far; with them, the ``inverter_dynamics`` level models its voltage and
current PI loops, its LC filter and its virtual impedance (Pogaku, Prodanović & Green 2007;
docs/inverter_model.md). The coupling inductor Lc, rLc between the filter capacitor and the bus
is the entry's ``coupling_r_ohm`` / ``coupling_x_ohm``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from droopdesign.config.reader import TableReader


@dataclass(frozen=True)
class InverterFilterSpec:
    """``[inverters.filter]``: the LC filter per phase.

    Attributes
    ----------
    lf_h : float
        Filter inductance Lf (H), > 0.
    rlf_ohm : float
        Its resistance rLf (ohm), ≥ 0.
    cf_f : float
        Filter capacitance Cf (F), > 0.
    """

    lf_h: float
    cf_f: float
    rlf_ohm: float = 0.0


@dataclass(frozen=True)
class InverterControlSpec:
    """``[inverters.control]``: the cascaded voltage and current PI loops (Pogaku 2007).

    Attributes
    ----------
    kpv : float
        Voltage-loop proportional gain (A/V), ≥ 0.
    kiv : float
        Voltage-loop integral gain (A/(V·s)), > 0.
    kpc : float
        Current-loop proportional gain (V/A), ≥ 0.
    kic : float
        Current-loop integral gain (V/(A·s)), > 0.
    feedforward : float
        Output-current feed-forward F of the voltage loop (dimensionless), ≥ 0.
    rv_ohm, lv_h : float
        Virtual impedance Rv (ohm) and Lv (H) in the voltage reference, ≥ 0 (0: none).
    """

    kpv: float
    kiv: float
    kpc: float
    kic: float
    feedforward: float = 0.0
    rv_ohm: float = 0.0
    lv_h: float = 0.0


@dataclass(frozen=True)
class GridFollowingSpec:
    """``[inverters.grid_following]``: a grid-following unit instead of the droop law
    (`droopdesign.model.components.outer.grid_following`): a current loop through its filter
    inductance (the entry's ``coupling_x_ohm``, ``coupling_r_ohm``) and an SRF-PLL.

    Attributes
    ----------
    kp_pll : float
        PLL proportional gain (rad/s per V of the filtered q voltage, V LL rms), > 0.
    ki_pll : float
        PLL integral gain (rad/s² per V), > 0.
    wlp_rad_s : float
        Corner of the PLL's voltage low-pass (rad/s), > 0.
    kpc : float
        Current-loop proportional gain (V/A), ≥ 0.
    kic : float
        Current-loop integral gain (V/(A·s)), > 0.
    dp_w_per_rad_s : float
        P–f support droop: P* = P0 − dp·(ω − ω0) (W per rad/s), ≥ 0 (0: constant P).
    dq_var_per_v : float
        Q–V support droop: Q* = Q0 − dq·(|v| − V0), |v| the filtered PCC voltage (var per V
        LL rms), ≥ 0 (0: constant Q).
    """

    kp_pll: float
    ki_pll: float
    wlp_rad_s: float
    kpc: float
    kic: float
    dp_w_per_rad_s: float = 0.0
    dq_var_per_v: float = 0.0

    #: The registered outer control it selects, and whether it forms the grid.
    component = "grid_following"
    forms_grid = False

    def flow_gains(self) -> tuple[float, float]:
        """(kp, kv') of the droop law its steady state follows in the droop power flow: P =
        P0 − dp·(ω* − ω0) is kp = 1/dp (∞: constant P); Q = Q0 is kv' = ∞; its Q–V support
        on the PCC voltage is no droop law of the flow: NaN."""
        kp = math.inf if self.dp_w_per_rad_s == 0 else 1.0 / self.dp_w_per_rad_s
        return kp, math.inf if self.dq_var_per_v == 0 else math.nan


def read_filter(r: TableReader) -> InverterFilterSpec:
    """The ``filter`` table of one inverter."""
    spec = InverterFilterSpec(
        lf_h=r.number("lf_h", gt=0.0),
        cf_f=r.number("cf_f", gt=0.0),
        rlf_ohm=r.number("rlf_ohm", default=0.0, ge=0.0),
    )
    r.finish()
    return spec


def read_control(r: TableReader) -> InverterControlSpec:
    """The ``control`` table of one inverter."""
    spec = InverterControlSpec(
        kpv=r.number("kpv", ge=0.0),
        kiv=r.number("kiv", gt=0.0),
        kpc=r.number("kpc", ge=0.0),
        kic=r.number("kic", gt=0.0),
        feedforward=r.number("feedforward", default=0.0, ge=0.0),
        rv_ohm=r.number("rv_ohm", default=0.0, ge=0.0),
        lv_h=r.number("lv_h", default=0.0, ge=0.0),
    )
    r.finish()
    return spec


def read_inverter_tables(
    r: TableReader,
) -> dict[str, InverterFilterSpec | InverterControlSpec | None]:
    """``{"filter": …, "control": …}`` of one ``[[inverters]]`` reader, or of ``[droop]`` (the
    defaults of every inverter that gives neither); both None: the ideal source.

    Raises
    ------
    ConfigError
        One table without the other, or a bad value in either.
    """
    fr = r.table("filter", required=False)
    cr = r.table("control", required=False)
    if (fr is None) != (cr is None):
        given, missing = ("filter", "control") if cr is None else ("control", "filter")
        table = r.key(missing)
        raise r.error(given, f"needs [{table}] too (the inverter model has both)")
    if fr is None or cr is None:
        return {"filter": None, "control": None}
    return {"filter": read_filter(fr), "control": read_control(cr)}


def read_outer(r: TableReader, inner_loops: bool, coupled: bool) -> GridFollowingSpec | None:
    """The spec of an outer control other than the droop law, from its table of one
    ``[[inverters]]`` reader (`InverterSpec.outer`); None: the droop law. `inner_loops`: the
    entry has its LC filter and PI loops; `coupled`: it has a coupling reactance.

    Raises
    ------
    ConfigError
        ``[inverters.grid_following]`` beside the LC filter and PI loops, without a coupling
        reactance (its filter inductance), or with a bad value.
    """
    t = r.table("grid_following", required=False)
    if t is None:
        return None
    if inner_loops:
        raise r.error(
            "grid_following", "a grid-following unit has its own current loop: not with "
            "[inverters.filter] and [inverters.control] (nor with [droop]'s)",
        )  # fmt: skip
    if not coupled:
        raise r.error(
            "grid_following", "needs coupling_x_ohm > 0: its filter inductance, which carries "
            "the current it controls",
        )  # fmt: skip
    spec = GridFollowingSpec(
        kp_pll=t.number("kp_pll", gt=0.0),
        ki_pll=t.number("ki_pll", gt=0.0),
        wlp_rad_s=t.number("wlp_rad_s", gt=0.0),
        kpc=t.number("kpc", ge=0.0),
        kic=t.number("kic", gt=0.0),
        dp_w_per_rad_s=t.number("dp_w_per_rad_s", default=0.0, ge=0.0),
        dq_var_per_v=t.number("dq_var_per_v", default=0.0, ge=0.0),
    )
    t.finish()
    return spec
