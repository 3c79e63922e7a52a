"""UniTeD: Unified Temporal Diffusion for joint perception and planning in end-to-end driving."""

__version__ = "0.1.0"
