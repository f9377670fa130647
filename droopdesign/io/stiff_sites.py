"""The import's hint for inverters that sit, with no coupling impedance, on a bus another
source holds stiff (docs/import.md, "Inverters").

An inverter imported without `--coupling-x-pu` is an ideal voltage source at its bus. Its
droop loop then closes over the branches at that bus: a branch of impedance |z| (ohm at
V_sys) carries V²/|z| W per radian of angle across it, so the loop's natural frequency
(kp·V²/|z| through the low-pass of corner wf) is about ω_n = √(wf·kp·V²/|z|) rad/s. A 20 kVA
inverter on a 20 kV feeder with Δf = 1 % of f0 reaches ω_n ≈ 1,000 rad/s, beyond ω0, where
the network's own modes are, and its droop modes are unstable (CIGRE MV with DER:
+2,000 1/s at the import's gains); with a coupling reactance of 0.1 pu of its rating (its
output filter or site transformer) the same sites are stable (docs/networks.md). The hint
names the sites whose ω_n reaches `STIFF_FRACTION`·ω0.
"""

from __future__ import annotations

import math
from typing import Any

#: The fraction of ω0 from which a site's droop loop is named (ω_n ≥ ω0/4: on the corpus the
#: unstable Kerber Dorfnetz sites are at 0.5·ω0, the stable case9 at 0.14·ω0).
STIFF_FRACTION = 0.25


def stiff_sites_warning(doc: dict[str, Any]) -> str | None:
    """One warning line naming the inverters of config document `doc` with no coupling
    impedance whose droop loop's natural frequency ω_n (module docstring) reaches
    `STIFF_FRACTION`·ω0, or None (also with fewer than two inverters)."""
    invs = doc["inverters"]
    if len(invs) < 2:
        return None
    v = float(doc["system"]["voltage_v"])
    w0 = 2 * math.pi * float(doc["system"]["frequency_hz"])
    z_min: dict[str, float] = {}
    for ln in doc["lines"]:
        z = math.hypot(float(ln["r_ohm"]), float(ln["x_ohm"]))
        for end in (ln["from"], ln["to"]):
            z_min[end] = min(z_min.get(end, math.inf), z)
    stiff = []
    for inv in invs:
        z = z_min.get(inv["bus"], math.inf)
        if "coupling_x_ohm" in inv or not 0 < z < math.inf:
            continue
        w_n = math.sqrt(float(inv["wf"]) * float(inv["kp"]) * v**2 / z)
        if w_n >= STIFF_FRACTION * w0:
            stiff.append((w_n, inv["name"]))
    if not stiff:
        return None
    w_n, name = max(stiff)
    return (
        f"{len(stiff)} of {len(invs)} inverters sit on a stiff bus with no coupling impedance "
        f"(their droop loop's natural frequency √(wf·kp·V²/|z|) over the bus's strongest branch "
        f"reaches {w_n:.0f} rad/s at {name!r}, ω0 = {w0:.0f} rad/s): give them their output "
        "filter or site transformer, e.g. --coupling-x-pu 0.1 --coupling-r-pu 0.01 "
        "(docs/import.md)"
    )
