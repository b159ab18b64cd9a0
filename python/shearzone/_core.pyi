# Type stubs of the compiled module (python/src/lib.rs); the public API is
# in shearzone/__init__.py.
from typing import Any

__version__: str

Source = tuple[str, str, str | None]

def presets() -> list[tuple[str, str]]: ...
def preset_text(name: str) -> str: ...
def scenario_toml(
    source: Source, overrides: list[str], realizations: int | None = None, seed: int | None = None
) -> str: ...
def continuum(source: Source, overrides: list[str]) -> str: ...
def run(
    source: Source,
    overrides: list[str],
    realizations: int | None,
    seed: int | None,
    backend: str,
    threads: int,
    adapter: str | None,
    out: str | None,
    force: bool,
    checkpoint_every: float | None,
    reporter: Any,
    part: tuple[int, int] | None = None,
    shard: bool = False,
) -> bytes | None: ...
def sweep(
    source: Source,
    overrides: list[str],
    realizations: int | None,
    param: str,
    values: str,
    gravity: str,
    fixed_geometry: bool,
    backend: str,
    threads: int,
    adapter: str | None,
    out: str | None,
    force: bool,
    reporter: Any,
) -> str | None: ...
def scenario_notices(
    source: Source, overrides: list[str], realizations: int | None = None, seed: int | None = None
) -> list[tuple[str, str]]: ...
def resume(
    out: str,
    backend: str,
    threads: int,
    adapter: str | None,
    checkpoint_every: float | None,
    reporter: Any,
) -> str: ...
def merge(dirs: list[str], out: str, force: bool, reporter: Any) -> str: ...
def analyse(
    dir: str, sets: list[str], out: str | None, force: bool, reporter: Any
) -> str: ...
def calibrate(
    source: Source,
    overrides: list[str],
    realizations: int | None,
    target: float,
    iterations: int,
    per_step: int,
    backend: str,
    threads: int,
    adapter: str | None,
    reporter: Any,
) -> str: ...
def main(argv: list[str]) -> int: ...
