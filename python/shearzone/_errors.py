"""The exceptions and warnings of the package (the engine's are built by
``shearzone._core`` through :func:`_from_engine`)."""

from __future__ import annotations

import difflib
import re

__all__ = [
    "BackendUnavailableError",
    "NoContinuumWarning",
    "ScenarioError",
    "ShearzoneError",
    "ShearzoneWarning",
]


class ShearzoneError(Exception):
    """An error of the shearzone engine, with the engine's message.

    Attributes (``None`` where they do not apply): ``field``, ``value`` and
    ``allowed`` of a bad input; ``out``, the folder a run that stopped part
    way wrote its partial result to, and ``realizations``, how many it holds;
    ``checkpoint``, where a run that may not replace ``out`` (``force=True``
    over a complete result) keeps them instead (``shearzone.resume(out)``
    finishes it); ``partial``, the Dataset of the realizations an in-memory
    run finished before it failed.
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
        checkpoint: str | None = None,
    ) -> None:
        super().__init__(message)
        self.field = field
        self.value = value
        self.allowed = allowed
        self.out = out
        self.realizations = realizations
        self.checkpoint = checkpoint
        self.partial = None


class ScenarioError(ShearzoneError, ValueError):
    """Bad input (what makes ``shearzone`` exit with code 2): a scenario field
    or an argument with an invalid value (``field``, ``value`` and ``allowed``
    name it), a file that does not parse, an output folder that may not be
    replaced. Nothing was computed or written."""


class BackendUnavailableError(ShearzoneError, RuntimeError):
    """The requested backend cannot be opened: ``backend="gpu"`` (or an
    ``adapter=`` filter) and no GPU adapter qualifies. ``backend="cpu"`` or
    ``"auto"`` run anyway."""


class OutOfMemoryError(ShearzoneError, MemoryError):
    """A buffer of the run could not be reserved (the engine reserves its
    big buffers fallibly instead of aborting): what finished is kept, as for
    any other failure part way (``out``, ``realizations``)."""


class ShearzoneWarning(UserWarning):
    """What the engine warns about before or during a run (a likely unit slip
    such as ``phi_deg = 1.2``, realizations left out). Raised at the line of
    your code that called :mod:`shearzone`; filter it with
    :func:`warnings.filterwarnings` like any other warning."""


class NoContinuumWarning(ShearzoneWarning):
    """The scenario has no noise-free (continuum) solution, so the result
    has no ``continuum_*`` values and no noise-free path to compare with."""


# The command line's words, as the Python parameters that mean the same.
_FLAGS = {
    "--set": "overrides",
    "--values": "values",
    "--param": "param",
    "--range": "range",
    "--shard": "shard",
    "--checkpoint-every": "checkpoint_every",
    "--target-top-width": "target_top_width",
    "--iterations": "iterations",
    "--per-step": "per_step",
    "--realizations": "realizations",
    "--seed": "seed",
    "--threads": "threads",
    "--adapter": "adapter",
    "--backend": "backend",
    "--gravity": "gravity",
    "--fixed-geometry": "fixed_geometry",
    "--out": "out",
    "--preset": "preset",
    "--scenario": "scenario",
}
_FLAG = re.compile(r"(?<![\w-])--[a-z][a-z-]*")
_RESUME = re.compile(r"`?shearzone resume ('[^']*'|\S+?)`?(?=[;,.)]?(\s|$))")


def pythonic(text: str | None) -> str | None:
    """A message or a field of the engine in the words of the Python API:
    ``--force`` → ``force=True``, ``--set`` → ``overrides``, ``shearzone resume
    OUT`` → ``shearzone.resume(OUT)``."""
    if text is None:
        return None
    text = _RESUME.sub(lambda m: f"shearzone.resume({m.group(1).strip(chr(39))!r})", text)
    text = text.replace("use --force", "pass force=True").replace("pass --force", "pass force=True")
    text = text.replace("with --force", "with force=True")
    text = text.replace("invalid option: ", "invalid argument: ")
    text = re.sub(r"--adapter ([\w.:#-]+)", r'adapter="\1"', text)
    return _FLAG.sub(lambda m: _FLAGS.get(m.group(0), m.group(0)), text)


# toml's "unknown field `x`, expected one of `a`, `b`" (serde's words).
_UNKNOWN = re.compile(r"unknown field `([^`]+)`, expected (?:one of )?(.*)(?:\s+in `([^`]+)`)?")
_OVERRIDE_KEY = re.compile(r"(?:overrides|--set) `?([A-Za-z_][\w.\[\]-]*)")


def _parse_field(message: str) -> tuple[str | None, str | None]:
    """The field a parse error names, and a "did you mean" for an unknown key."""
    m = _UNKNOWN.search(message)
    if m:
        key = m.group(1)
        expected = re.findall(r"`([^`]+)`", m.group(2))
        table = m.group(3)
        close = difflib.get_close_matches(key, expected, n=1)
        hint = f"did you mean `{close[0]}`?" if close else None
        return (f"{table}.{key}" if table else key), hint
    m = _OVERRIDE_KEY.search(message)
    if m:
        return m.group(1).rstrip(":"), None
    return None, None


def _from_engine(class_name: str, kind: str, message: str, **kw) -> ShearzoneError:
    """The exception for an engine error (called by ``shearzone._core``)."""
    message = pythonic(message)
    kw["field"] = pythonic(kw.get("field"))
    if kw.get("allowed") is not None:
        kw["allowed"] = pythonic(kw["allowed"])
    if class_name == "ScenarioError" and kw.get("field") is None:
        field, hint = _parse_field(message)
        kw["field"] = field
        if hint:
            message = f"{message.rstrip()} ({hint})"
    if kind == "output_exists":
        kw["field"], kw["allowed"] = "out", "a new or empty folder, or force=True"
        kw["value"] = None if kw.get("out") is None else str(kw["out"])
    if kind == "no_adapter":
        return BackendUnavailableError(message, **kw)
    if kind == "out_of_memory":
        return OutOfMemoryError(message, **kw)
    cls = ScenarioError if class_name == "ScenarioError" else ShearzoneError
    return cls(message, **kw)
