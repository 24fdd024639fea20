"""PEARL: zero-shot cross-task preference transfer and robust reward learning (ICML 2024)."""

__version__ = "0.1.0"
