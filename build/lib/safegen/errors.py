"""Exceptions raised by safegen.  Every user-facing failure is one of these, with a message
that says what is wrong and what to change; the CLI prints it and exits with status 2."""


class SafegenError(Exception):
    """Base class of all safegen errors."""


class DeclarationError(SafegenError):
    """A plant, controller or scenario declaration is invalid (shapes, signs, infeasible sets)."""


class ParameterError(SafegenError):
    """A parameter value (default or ``--set NAME=VALUE``) is unknown, malformed or out of range."""


class BuildError(SafegenError):
    """Code generation or compilation failed."""


class RunError(SafegenError):
    """A run could not be carried out (missing build, harness failure)."""


class ResultError(SafegenError):
    """A run's result files (trajectory.csv, summary.json) are missing, unreadable or from another model."""
