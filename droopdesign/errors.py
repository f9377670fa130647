"""Exception types shared by every layer.

`InputError` is anything a user can fix in their input (exit code 2 at the CLI); every other
`DroopDesignError` is an internal failure (exit code 1).
"""

from __future__ import annotations


class DroopDesignError(Exception):
    """Base class of every error droopdesign raises on purpose."""

    exit_code = 1


class InputError(DroopDesignError):
    """Bad user input: names the file, the key and the rule broken.

    Parameters
    ----------
    key : str
        Dotted path of the offending key, e.g. ``lines[2].r_ohm`` (array indices count from 0).
    rule : str
        What is wrong and, where possible, how to fix it.
    file : str, optional
        The input file; attached later by the layer that knows it (see `with_file`).
    """

    exit_code = 2

    def __init__(self, key: str, rule: str, file: str | None = None) -> None:
        self.key = key
        self.rule = rule
        self.file = file
        super().__init__(self._text())

    def _text(self) -> str:
        head = f"{self.file}: " if self.file else ""
        return f"{head}{self.key}: {self.rule}" if self.key else f"{head}{self.rule}"

    def with_file(self, file: str) -> InputError:
        """Return the same error with `file` attached (unless one is already set)."""
        if self.file is None:
            self.file = file
            self.args = (self._text(),)
        return self

    def __str__(self) -> str:
        return self._text()


class ConfigError(InputError):
    """A config file breaks the schema (type, range, unknown key, topology)."""


class OperatingPointError(InputError):
    """No operating point exists (power flow has no solution) for the given input."""
