"""The version of occbench (``pyproject.toml`` states the same; results record it as ``occbench_version``)."""

__version__ = "0.1.0"
