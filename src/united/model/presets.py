"""Size presets of the UniTeD model (a registry, as DiT's ``DiT_models``): name -> constructor kwargs.

`anchor_counts` says how many anchors per task the preset expects (used by ``python -m united.anchors`` and tests).
"""

from __future__ import annotations

PRESETS: dict[str, dict] = {
    # tiny CPU model for tests and smoke runs
    "cpu": {
        "backbone": {"name": "resnet18", "pretrained": False, "out_indices": (2, 3, 4), "num_levels": 3},
        "dim": 64,
        "num_blocks": 2,
        "num_heads": 4,
        "num_views": 6,
        "num_levels": 3,
        "image_hw": (64, 128),
        "decoder": {"ffn_ratio": 2.0, "num_freqs": 4, "num_learnable_pts": 2},
        "memory": {"mode": "ttm", "queue_len": 3, "topk": {"agent": 16, "map": 8, "plan": 4, "path": 4, "traj": 4}},
        "anchor_counts": {"agent": 48, "map": 24, "plan": 16, "path": 8, "traj": 8},
    },
    # the paper's configuration (Method / appendix; 900 / 100 / 24 anchors, C = 256, L = 6)
    "paper": {
        "backbone": {"name": "resnet34", "pretrained": False, "out_indices": (1, 2, 3, 4), "num_levels": 4},
        "dim": 256,
        "num_blocks": 6,
        "num_heads": 8,
        "num_views": 8,
        "num_levels": 4,
        "image_hw": (352, 640),
        "decoder": {},
        "memory": {"mode": "ttm", "queue_len": 3, "topk": {"agent": 600, "map": 33, "plan": 6, "path": 6, "traj": 6}},
        "anchor_counts": {"agent": 900, "map": 100, "plan": 24, "path": 12, "traj": 12},
    },
}


def get_preset(name: str) -> dict:
    """A deep-enough copy of preset `name` (clear error for unknown names)."""
    if name not in PRESETS:
        raise KeyError(f"unknown UniTeD preset {name!r}; available: {sorted(PRESETS)}")
    return {k: (dict(v) if isinstance(v, dict) else v) for k, v in PRESETS[name].items()}
