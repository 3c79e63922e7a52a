"""Procedural multi-view driving world: the project's embedded default dataset
(see ``python -m united.data.synthetic -h``)."""

from united.data.synthetic.render import RenderConfig, SceneRenderer
from united.data.synthetic.rigs import RIGS, CameraSpec, register_rig, rig_cameras
from united.data.synthetic.storage import DatasetSettings, SyntheticSource, ensure_synthetic, generate_dataset
from united.data.synthetic.world import EgoControl, World, WorldConfig, simulate

__all__ = [
    "RIGS",
    "CameraSpec",
    "DatasetSettings",
    "EgoControl",
    "RenderConfig",
    "SceneRenderer",
    "SyntheticSource",
    "World",
    "WorldConfig",
    "ensure_synthetic",
    "generate_dataset",
    "register_rig",
    "rig_cameras",
    "simulate",
]
