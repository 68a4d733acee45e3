"""Experts: controllers on privileged simulator state that label every visited state."""

from dagger_lightning.experts.pid import ExpertConfig, PIDExpert

__all__ = ["ExpertConfig", "PIDExpert"]
