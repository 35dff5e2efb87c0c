"""Command-line tools: ``python -m viptl.cli.<name>`` (record, replay, report, preview)."""
