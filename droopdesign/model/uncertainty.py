"""Operating-point uncertainty: the droop-equivalent of a dispatch, and perturbed configs.

In ``dispatch`` mode every inverter's P and Q are fixed, so a change of a load or of a line
impedance has nowhere to go: the dispatch would simply have no solution. The physically right
model of such a change is the droop controller itself. `droop_equivalent` turns a dispatch
config into the ``droop`` config whose equilibrium at the nominal loads and lines *is* the
dispatch operating point (set-points P0, Q0, E0 and ω0 taken from that point); `perturbed`
scales loads and line impedances of a config, so a load step or an impedance error becomes a
new droop operating point. Both are pure functions of frozen configs.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import replace

from droopdesign import names
from droopdesign.config import Config
from droopdesign.errors import ConfigError
from droopdesign.model.operating_point import operating_point
from droopdesign.model.system import system_from_config


def droop_equivalent(config: Config) -> Config:
    """The ``droop``-mode config whose equilibrium at nominal loads is the dispatch point.

    Each inverter's set-points become those of the dispatch operating point (quasi-static
    network, `droopdesign.model.operating_point`):

    - P0 = the realized P (W) and Q0 = the realized Q (var) of the dispatch point. These equal
      the dispatched ``p_w``, ``q_var`` up to the dispatch residual (published data is rounded:
      a few W on the paper's case I); the realized values make the point an *exact* droop
      equilibrium, which the dispatched ones would not.
    - E0 = c·|E_i| (V, in the config's voltage basis, c = ``config.basis_scale``).
    - f0 = the system frequency (Hz): the dispatch point runs at the nominal frequency.

    At these set-points every droop term vanishes (P = P0, Q = Q0, ω = ω0, |E| = E0), so the
    droop power flow is solved by the dispatch voltages for any gains. Gains and everything
    else are kept.

    Parameters
    ----------
    config : Config
        A validated config. A ``droop``-mode config is returned unchanged.

    Returns
    -------
    Config
        With ``operating_point.mode = "droop"``.

    Raises
    ------
    OperatingPointError
        If the dispatch has no operating point.
    """
    if not names.fixed_equilibrium(config.operating_point.mode):
        return config
    system = system_from_config(config)
    op = operating_point(system)
    c = system.basis_scale
    f0 = config.system.frequency_hz
    inverters = tuple(
        replace(
            inv,
            p_w=float(op.p_w[i]),
            q_var=float(op.q_var[i]),
            e0_v=float(c * abs(op.e[i])),
            f0_hz=f0,
        )
        for i, inv in enumerate(config.inverters)
    )
    return replace(
        config,
        inverters=inverters,
        operating_point=replace(config.operating_point, mode=names.DROOP),
    )


def perturbed(
    config: Config,
    load_scale: Mapping[str, float],
    impedance_scale: Mapping[str, float],
) -> Config:
    """`config` with scaled loads and line impedances.

    Parameters
    ----------
    config : Config
    load_scale : mapping of bus name to float
        Factor (> 0) on the named bus's load: its ``p_w`` and ``q_var`` (W, var) are both
        multiplied, so the load's power factor is kept. Buses not named keep their load.
    impedance_scale : mapping of line name to float
        Factor (> 0) on the named line's series impedance: ``r_ohm`` and ``x_ohm`` are both
        multiplied (its shunt ``b_siemens`` is kept). Lines not named are unchanged.

    Returns
    -------
    Config
        A new config (same operating-point mode). Use it with a ``droop``-mode config (e.g.
        from `droop_equivalent`): in ``dispatch`` mode the inverters' powers stay fixed, so a
        changed load cannot be absorbed.

    Raises
    ------
    ConfigError
        For an unknown bus or line name, a bus without a load, or a factor that is not a finite
        positive number.
    """
    buses = {b.name: k for k, b in enumerate(config.buses)}
    lines = {ln.name: k for k, ln in enumerate(config.lines)}
    new_buses = list(config.buses)
    for name, s in load_scale.items():
        if name not in buses:
            known = ", ".join(repr(b) for b in buses)
            raise ConfigError(f"load_scale[{name!r}]", f"unknown bus {name!r} (buses: {known})")
        k = buses[name]
        _check_factor(f"load_scale[{name!r}]", s)
        load = config.buses[k].load
        if load is None:
            raise ConfigError(f"load_scale[{name!r}]", f"bus {name!r} has no load to scale")
        new_buses[k] = replace(
            config.buses[k],
            load=replace(load, p_w=load.p_w * float(s), q_var=load.q_var * float(s)),
        )
    new_lines = list(config.lines)
    for name, s in impedance_scale.items():
        if name not in lines:
            known = ", ".join(repr(n) for n in lines)
            raise ConfigError(
                f"impedance_scale[{name!r}]", f"unknown line {name!r} (lines: {known})"
            )
        _check_factor(f"impedance_scale[{name!r}]", s)
        k = lines[name]
        ln = config.lines[k]
        new_lines[k] = replace(ln, r_ohm=ln.r_ohm * float(s), x_ohm=ln.x_ohm * float(s))
    return replace(config, buses=tuple(new_buses), lines=tuple(new_lines))


def _check_factor(key: str, s: float) -> None:
    try:
        ok = math.isfinite(float(s)) and float(s) > 0 and not isinstance(s, bool)
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise ConfigError(key, f"a scale factor must be a finite number > 0, got {s!r}")
