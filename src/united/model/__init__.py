"""UniTeD model: the tasks, the Unified Diffusion Decoder, heads, losses and the assembled model."""

from united.model.decoder import UnifiedDiffusionDecoder
from united.model.tasks import TASKS, TaskSpec
from united.model.united import UniTeD

__all__ = ["UniTeD", "UnifiedDiffusionDecoder", "TASKS", "TaskSpec"]
