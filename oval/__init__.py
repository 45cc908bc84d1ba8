"""OVAL: Open-Vocabulary Automatic Labeling."""

__version__ = "0.1.0"
