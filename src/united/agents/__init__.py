"""Planner agents ("agent" as in navsim and the CARLA leaderboard: the ego's driving policy, not a detected object)
behind one interface, ``PlannerAgent``: ``plan(frame) -> Plan`` per frame, ``reset()`` per stream. The baselines
(``united.agents.baselines``), a checkpoint with its streaming memory (``united.agents.model.ModelPlanner``, shared
by the PDM evaluation, the closed loop and the benchmark adapters), and the adapters to the official benchmarks:
``united.agents.navsim.UniTeDAgent`` (navsim's agent interface) and ``united.agents.carla`` (the CARLA
leaderboard's, for Bench2Drive); those two import their simulators' packages only where installed."""

from united.agents.base import PlannerAgent
from united.agents.baselines import AGENTS, ConstantVelocityAgent, ExpertAgent, StationaryAgent, build_agent

__all__ = [
    "AGENTS",
    "ConstantVelocityAgent",
    "ExpertAgent",
    "PlannerAgent",
    "StationaryAgent",
    "build_agent",
]
