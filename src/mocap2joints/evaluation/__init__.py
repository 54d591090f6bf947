"""Evaluation: errors and statistical tests, figures, the Markdown report."""
