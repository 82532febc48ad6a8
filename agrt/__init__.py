"""agrt: realtime deployment runtime for active-vision point-cloud manipulation policies."""

__version__ = "0.1.0"
