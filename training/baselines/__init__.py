"""Holistic baseline networks for the occlusion benchmark."""
