"""Planners: the open-loop baselines (``plan(clip) -> (8, 3)``), the checkpoint planner shared by the closed
loop and the benchmark adapters (``united.agents.model``), and the NAVSIM / CARLA agent adapters."""

from united.agents.baselines import AGENTS, Agent, ConstantVelocityAgent, ExpertAgent, StationaryAgent, build_agent

__all__ = ["AGENTS", "Agent", "ConstantVelocityAgent", "ExpertAgent", "StationaryAgent", "build_agent"]
