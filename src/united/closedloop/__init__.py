"""Closed-loop driving in the synthetic world: routes, the plan-following controller, the CARLA leaderboard's
route criteria and records, and the per-route video (``python -m united.drive``)."""
