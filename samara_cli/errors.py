"""The one error hierarchy of samara.

Every failure that is the user's data (not a bug of ours) is a :class:`SamaraError`.
The CLI turns it into one line, ``samara: error: FILE: message``, and exit status 1.
Library code raises these and never prints.
"""

from __future__ import annotations


class SamaraError(Exception):
    """Base class: a problem with the user's input, named by file and, where known, place.

    Parameters
    ----------
    message : str
        What is wrong, in one line, in the user's terms.
    path : str, optional
        The file the problem is in. The CLI fills it in where a stage does not know it.
    where : str, optional
        A place inside the file: ``"line 12"``, ``"frame 3051"``, ``"key markers.tip"``.
    """

    def __init__(self, message: str, path: str | None = None, where: str | None = None):
        super().__init__(message)
        self.message = message
        self.path = path
        self.where = where

    def with_path(self, path: str) -> SamaraError:
        """Return self with ``path`` filled in if it was not set."""
        if self.path is None:
            self.path = str(path)
        return self

    def one_line(self) -> str:
        """The message as the CLI prints it, without the ``samara: error:`` prefix."""
        parts = []
        if self.path:
            parts.append(str(self.path))
        if self.where:
            parts.append(self.where)
        parts.append(" ".join(self.message.split()))
        return ": ".join(parts)

    def __str__(self) -> str:  # pragma: no cover - convenience
        return self.one_line()


class InputError(SamaraError):
    """A file is missing, unreadable or its content is invalid (bad value, gap, range)."""


class FormatError(InputError):
    """A file is not in the format expected, or is corrupt or truncated."""


class ConfigError(InputError):
    """A vehicle or model TOML file has a missing key, a wrong type or an implausible value."""


class StageError(SamaraError):
    """A stage cannot produce a meaningful result from valid-looking input
    (no revolution found, no steady segment, singular regression...)."""


class IdentificationError(StageError):
    """System identification is ill-posed: names the parameters concerned."""
