"""Marker pre-processing, in order: spikes and gaps, palm-frame registration, filters."""
