"""droopdesign: droop-controller design and stability analysis for grid-forming inverters.

The package is layered; dependencies run one way::

    config -> network -> model -> analysis -> {design, simulate} -> validate
           -> pipeline -> report -> cli
"""

__version__ = "0.1.0"
