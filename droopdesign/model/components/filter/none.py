"""Filter: none; the converter's voltage is the source voltage at the inverter's node."""

from __future__ import annotations

from types import MappingProxyType
from typing import Any

from droopdesign.model.components import base
from droopdesign.model.components.base import Component, Context


class NoFilter(Component):
    """v_s = v_i (V)."""

    slot = "filter"
    name = "none"
    provides = (base.VS_D, base.VS_Q)
    requires = (base.VI_D, base.VI_Q)
    aliases = MappingProxyType({base.VS_D: base.VI_D, base.VS_Q: base.VI_Q})

    def outputs(self, ctx: Context) -> dict[str, Any]:
        return {base.VS_D: ctx.signal(base.VI_D), base.VS_Q: ctx.signal(base.VI_Q)}
