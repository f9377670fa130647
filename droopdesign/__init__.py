"""droopdesign: droop-controller design and stability analysis for grid-forming inverters.

The package is layered; dependencies run one way::

    config -> network -> model -> analysis -> {design, simulate} -> validate
           -> pipeline -> report -> api -> cli

Its Python API (docs/api.md) is imported on first use::

    import droopdesign as dd
    case = dd.load("configs/paper_case1.toml")
    an = dd.analyze(case)          # an.eigenvalues, an.margins, an.to_statespace(), an.plot()
    des = dd.design(case)          # des.gains, des.config (the designed case), des.save(...)
    run = dd.simulate(case)        # run.passed, run.timeseries, run.plot()

`design` and `simulate` share their names with the subpackages ``droopdesign.design`` and
``droopdesign.simulate``: the package attributes stay the API's functions, and the
subpackages are imported by their full names (``from droopdesign.design import base``).
"""

from __future__ import annotations

import sys
import types
from types import MappingProxyType

from droopdesign._lazy import lazy_names

__version__ = "0.1.0"

#: Public name → the module that defines it.
_WHERE = MappingProxyType(
    {
        "Case": "droopdesign.api.case",
        "load": "droopdesign.api.case",
        "from_pandapower": "droopdesign.api.case",
        "analyze": "droopdesign.api.jobs",
        "design": "droopdesign.api.jobs",
        "simulate": "droopdesign.api.jobs",
        "sweep": "droopdesign.api.jobs",
        "Analysis": "droopdesign.api.results",
        "Design": "droopdesign.api.results",
        "Run": "droopdesign.api.results",
        "Sweep": "droopdesign.api.results",
        "ConfigError": "droopdesign.errors",
        "InputError": "droopdesign.errors",
    }
)

__all__ = sorted(_WHERE)

#: The API functions named like subpackages: importing the subpackage must not replace them.
_SHADOWED = frozenset({"design", "simulate"})


class _Package(types.ModuleType):
    """The package module: setting a subpackage as the attribute of an API function's name
    (what importing ``droopdesign.design`` does) is ignored; the subpackage stays in
    ``sys.modules``."""

    def __setattr__(self, name: str, value: object) -> None:
        if name in _SHADOWED and isinstance(value, types.ModuleType):
            return
        super().__setattr__(name, value)


#: The public names, imported from their modules on first use (`droopdesign._lazy`).
__getattr__, __dir__ = lazy_names(__name__, _WHERE, globals())

sys.modules[__name__].__class__ = _Package
