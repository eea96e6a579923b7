"""Metrics of the paper, the side-by-side benchmark and its default suite."""
