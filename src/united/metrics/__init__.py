"""Evaluation metrics (detection, tracking, map, motion, planning); import the submodules directly."""
