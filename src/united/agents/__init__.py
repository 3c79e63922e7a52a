"""Planners: the open-loop baselines (``plan(clip) -> (8, 3)``), the checkpoint planner shared by the closed
loop and the benchmark adapters (``united.agents.model``), and the agents of the official benchmarks:
``united.agents.navsim.UniTeDAgent`` (navsim's agent interface) and ``united.agents.carla`` (the CARLA
leaderboard's, for Bench2Drive); those two import their simulators' packages only where installed."""

from united.agents.baselines import AGENTS, Agent, ConstantVelocityAgent, ExpertAgent, StationaryAgent, build_agent

__all__ = ["AGENTS", "Agent", "ConstantVelocityAgent", "ExpertAgent", "StationaryAgent", "build_agent"]
