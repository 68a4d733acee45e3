"""Evaluation of policies across palettes; reports, videos and attention maps."""
