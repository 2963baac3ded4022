"""Readers and writers: sequences (video, folders, datasets) and trajectories."""
