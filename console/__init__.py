"""The ``tandem`` command and its applications."""

__version__ = "0.1.0"
