"""``--figures`` and ``--figure-units`` of the commands that draw figures."""

from __future__ import annotations

import argparse

from droopdesign.names import FIGURE_SETS, FIGURE_UNITS


def add_figure_arguments(parser: argparse.ArgumentParser) -> None:
    """Add ``--figures {main,all,none}`` and ``--figure-units {pu,si}`` to a command."""
    g = parser.add_argument_group("figures")
    g.add_argument(
        "--figures",
        choices=FIGURE_SETS,
        default="main",
        help="main (default): the figures looked at first (simulate: P, Q, |E|, f of every "
        "inverter; design: eigenvalues and response before / after); all: every figure "
        "(`report` draws the others from the records); none",
    )
    g.add_argument(
        "--figure-units",
        choices=FIGURE_UNITS,
        default="pu",
        help="pu (default): P, Q per unit of each unit's rating, voltages of the nominal "
        "voltage; si: kW, kvar, V",
    )
