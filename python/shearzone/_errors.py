"""The exceptions the engine raises (built by ``shearzone._core``)."""

from __future__ import annotations

__all__ = ["ShearzoneError", "ScenarioError"]


class ShearzoneError(Exception):
    """An error of the shearzone engine, with the engine's message.

    Attributes (``None`` where they do not apply): ``field``, ``value`` and
    ``allowed`` of a bad input; ``out``, the folder a run that stopped part
    way wrote its partial result to, and ``realizations``, how many it holds.
    """

    def __init__(
        self,
        message: str,
        *,
        field: str | None = None,
        value: str | None = None,
        allowed: str | None = None,
        out: str | None = None,
        realizations: int | None = None,
    ) -> None:
        super().__init__(message)
        self.field = field
        self.value = value
        self.allowed = allowed
        self.out = out
        self.realizations = realizations


class ScenarioError(ShearzoneError, ValueError):
    """Bad input (what makes ``shearzone`` exit with code 2): a scenario field
    or an argument with an invalid value (``field``, ``value`` and ``allowed``
    name it), a file that does not parse, an output folder that may not be
    replaced. Nothing was computed or written."""
