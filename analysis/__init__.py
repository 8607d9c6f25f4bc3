"""Metrics, statistics and figures from exported run directories (never imports SUMO)."""
