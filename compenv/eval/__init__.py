"""Measurement: the evaluation loop and its agent adapters, reports and statistics, plots, and
identification metrics."""
