"""Fusion of several stereo rigs into one world track set with global identities."""
