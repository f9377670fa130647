"""The Python API (docs/api.md): `droopdesign.load`, `from_pandapower`, `analyze`, `design`,
`simulate`, `sweep` and their results, exported lazily by the package itself
(``import droopdesign as dd``)."""
