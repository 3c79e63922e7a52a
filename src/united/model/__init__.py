"""UniTeD model: the Unified Diffusion Decoder, heads, losses and the assembled model."""

from united.model.decoder import UnifiedDiffusionDecoder
from united.model.presets import PRESETS, get_preset
from united.model.united import UniTeD

__all__ = ["UniTeD", "UnifiedDiffusionDecoder", "PRESETS", "get_preset"]
