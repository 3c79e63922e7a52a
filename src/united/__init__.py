"""UniTeD: Unified Temporal Diffusion for joint perception and planning in end-to-end driving."""

__version__ = "0.1.0"


def load_checkpoint(path, map_location: str = "cpu"):
    """``(system, cfg)`` from a checkpoint written by ``united.train``: a local file, loaded with ``weights_only=True``,
    its stored config refused if it names a ``_target_`` that the project's ``conf/`` does not give that key."""
    from united.utils.checkpoint import load_checkpoint as _load

    return _load(path, map_location=map_location)
