"""pipebotd: onboard software of the rolling-aerial pipe-inspection robot."""

__version__ = "0.1.0"
