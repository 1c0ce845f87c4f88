"""Hydra configuration of npss-run (installed as npss.conf)."""
