"""Measurement: the first-order low-pass of corner wf on the power at the measurement point
(the paper's): P + jQ = v_m·conj(i_o), passed on to the outer control, whose states hold the
low-pass (`droopdesign.model.components.outer.droop`). No states of its own."""

from __future__ import annotations

from typing import Any

from droopdesign.model.components import base
from droopdesign.model.components.base import Component, Context


class Lowpass(Component):
    """P_m + jQ_m = v_m·conj(i_o) (W, var), the low-pass in the outer control."""

    slot = "measurement"
    name = "lowpass"
    provides = (base.P_M, base.Q_M)
    requires = (base.VM_D, base.VM_Q, base.IO_D, base.IO_Q)
    lowpass = True

    def outputs(self, ctx: Context) -> dict[str, Any]:
        return dict(zip((base.P_M, base.Q_M), measured_power(ctx), strict=True))


def measured_power(ctx: Context) -> tuple[Any, Any]:
    """(P, Q) = (v_d·i_d + v_q·i_q, v_q·i_d − v_d·i_q) (W, var) at the measurement point."""
    vd, vq = ctx.signal(base.VM_D), ctx.signal(base.VM_Q)
    cd, cq = ctx.signal(base.IO_D), ctx.signal(base.IO_Q)
    return vd * cd + vq * cq, vq * cd - vd * cq
