"""lprbench: a benchmark and evaluation harness for LiDAR place recognition."""

__version__ = "0.1.0"
