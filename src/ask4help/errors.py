"""Errors a user can cause. The CLI prints them as one line and exits with code 2."""


class Ask4HelpError(Exception):
    """Base class for every user-facing error (bad flag value, bad file, unknown id)."""


class UnknownChoiceError(Ask4HelpError, ValueError):
    """A name (task, split, scene, category, helper...) that is not one of the valid choices."""

    def __init__(self, what: str, value: object, choices):
        choices = list(choices)
        shown = ", ".join(map(str, choices[:12])) + (", ..." if len(choices) > 12 else "")
        super().__init__(f"unknown {what} {value!r}; expected one of: {shown}")
        self.what, self.value, self.choices = what, value, choices


class CheckpointError(Ask4HelpError):
    """A checkpoint that is missing, truncated, not a checkpoint, or made for something else."""


class InvalidValueError(Ask4HelpError, ValueError):
    """A flag or parameter value outside its valid range."""
