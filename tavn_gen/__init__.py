"""tavn-gen: code-generating controller toolkit for target-aware visual navigation."""
__version__ = "0.1.0"

from .binding import Planner, Tracker  # noqa: E402
from .config import Config, ConfigError, load_config  # noqa: E402

__all__ = ["Config", "ConfigError", "Planner", "Tracker", "load_config", "__version__"]
