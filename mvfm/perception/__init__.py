"""Perception: the feature-extraction backbone (M_ext), the head plugin protocol and the head registry."""
