"""hoflon: Hybrid Offline Learning + Online Optimization for process transitions."""

__all__ = ["__version__"]

__version__ = "0.1.0"
