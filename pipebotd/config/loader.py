"""Load TOML into the config models, turning every problem into one clear line.

A problem reads ``FILE:LINE: field.path: reason``; the line is the one TOML
gives for a syntax error, or the line where the offending key is written (found
by a small scan of the file; omitted when the key is missing altogether).
"""

from __future__ import annotations

import re
import tomllib
from pathlib import Path
from typing import Any, TypeVar

from pydantic import BaseModel, ValidationError

from pipebotd.config.models import PipebotConfig
from pipebotd.config.scenario import Scenario

M = TypeVar("M", bound=BaseModel)


class ConfigError(Exception):
    """A configuration file is missing, unreadable or invalid. ``problems`` holds one line each."""

    def __init__(self, problems: list[str]) -> None:
        super().__init__("\n".join(problems))
        self.problems = problems


_HEADER = re.compile(r"^\s*\[\[?\s*([^\]]+?)\s*\]\]?\s*(#.*)?$")
_KEY = re.compile(r"^\s*([A-Za-z0-9_\-\"']+)\s*=")


def _locate(text: str, loc: tuple[int | str, ...]) -> int | None:
    """Best-effort line of the key at ``loc`` (a pydantic error location)."""
    names = [str(p) for p in loc if isinstance(p, str)]
    if not names:
        return None
    table: list[str] = []
    found: int | None = None
    for lineno, line in enumerate(text.splitlines(), start=1):
        header = _HEADER.match(line)
        if header:
            table = [s.strip().strip('"') for s in header.group(1).split(".")]
            if table == names:
                found = found or lineno
            continue
        key = _KEY.match(line)
        if key:
            path = [*table, key.group(1).strip("\"'")]
            if path == names:
                return lineno
            if found is None and path == names[: len(path)] and len(path) > len(table):
                found = lineno
    return found


def _format(path: Path, text: str, err: ValidationError) -> list[str]:
    problems = []
    for e in err.errors():
        loc = tuple(e["loc"])
        field = ".".join(str(p) for p in loc) or "(top level)"
        line = _locate(text, loc)
        where = f"{path}:{line}" if line else str(path)
        msg = e["msg"]
        if e["type"] == "extra_forbidden":
            msg = "unknown key (not a setting of this section)"
        elif e["type"] == "missing":
            msg = "required key is missing"
        problems.append(f"{where}: {field}: {msg}")
    return problems


def read_toml(path: Path) -> tuple[dict[str, Any], str]:
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError([f"{path}: file not found"]) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError([f"{path}: cannot read: {exc}"]) from None
    try:
        return tomllib.loads(text), text
    except tomllib.TOMLDecodeError as exc:
        m = re.search(r"\(at line (\d+), column (\d+)\)", str(exc))
        reason = re.sub(r"\s*\(at line.*\)", "", str(exc))
        where = f"{path}:{m.group(1)}" if m else str(path)
        raise ConfigError([f"{where}: TOML syntax error: {reason}"]) from None


def load_model(path: Path | str, model: type[M]) -> M:
    path = Path(path)
    data, text = read_toml(path)
    try:
        return model.model_validate(data)
    except ValidationError as err:
        raise ConfigError(_format(path, text, err)) from None


def load_config(path: Path | str) -> PipebotConfig:
    return load_model(path, PipebotConfig)


def load_scenario(path: Path | str) -> Scenario:
    return load_model(path, Scenario)


def resolve_scenario_path(config: PipebotConfig, config_path: Path) -> Path:
    """The scenario a robot config names: as written, or relative to the config's checkout
    (``config/dry-run.toml`` names ``config/scenarios/…``, found from any working directory)."""
    path = config.mission.scenario
    if not path.is_absolute() and not path.exists():
        candidate = config_path.parent.parent / path
        if candidate.exists():
            return candidate
    return path


def detect_kind(path: Path | str) -> type[BaseModel]:
    """A scenario file has ``arrays``; a robot config does not."""
    data, _ = read_toml(Path(path))
    return Scenario if "arrays" in data else PipebotConfig
