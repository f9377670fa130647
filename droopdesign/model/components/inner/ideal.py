"""Inner control: the ideal source, v_i = e (the converter makes the outer control's voltage
exactly; the paper's model). No states."""

from __future__ import annotations

from types import MappingProxyType
from typing import Any

from droopdesign.model.components import base
from droopdesign.model.components.base import Component, Context


class Ideal(Component):
    """v_i = e (V)."""

    slot = "inner"
    name = "ideal"
    provides = (base.VI_D, base.VI_Q)
    requires = (base.E_D, base.E_Q)
    aliases = MappingProxyType({base.VI_D: base.E_D, base.VI_Q: base.E_Q})

    def outputs(self, ctx: Context) -> dict[str, Any]:
        return {base.VI_D: ctx.signal(base.E_D), base.VI_Q: ctx.signal(base.E_Q)}
