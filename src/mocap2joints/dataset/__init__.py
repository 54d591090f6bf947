"""Datasets: the manifest, batch conversion (tasks, runners, run records) and ground truth."""
