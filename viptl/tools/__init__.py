"""Command-line tools: ``python -m viptl.tools.<name> [overrides]``."""
