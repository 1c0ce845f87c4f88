"""Command-line entry points (installed as npss.cli)."""
