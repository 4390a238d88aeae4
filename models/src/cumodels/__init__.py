"""cu models: the two-stage detector of cu in PyTorch (see models/README.md)."""

__version__ = "0.1.0"
