"""Configuration models and their TOML loader."""

from pipebotd.config.loader import ConfigError, load_config, load_scenario
from pipebotd.config.models import PipebotConfig
from pipebotd.config.scenario import Scenario

__all__ = ["ConfigError", "PipebotConfig", "Scenario", "load_config", "load_scenario"]
