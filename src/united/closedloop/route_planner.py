"""The route as a leaderboard agent is given it: the dense route thinned to its key points
(leaderboard/utils/route_manipulation.py ``downsample_route``, called with 50 m by ``AutonomousAgent.set_global_plan``),
each with CARLA's RoadOption, and Bench2DriveZoo's ``RoutePlanner(4.0, 50.0)`` (team_code/planner.py) that hands
the agent the next key point (its controller's steering target) and that point's option (its command)."""

from __future__ import annotations

import numpy as np

# agents/navigation/local_planner.py RoadOption values
LEFT, RIGHT, STRAIGHT, LANEFOLLOW, CHANGELANELEFT, CHANGELANERIGHT = 1, 2, 3, 4, 5, 6
MIN_DISTANCE, MAX_DISTANCE = 4.0, 50.0  # RoutePlanner(4.0, 50.0) as the Zoo's agents build it
SAMPLE_FACTOR = 50.0  # metres: set_global_plan's downsample_route(global_plan_world_coord, 50)


def downsample_route(points: np.ndarray, options: list[int], sample_factor: float = SAMPLE_FACTOR) -> list[int]:
    """Indices of the key points of a dense route (``points`` (R, 2), one RoadOption each): its first and last
    point, every lane change, every point where the option changes (entering or leaving a junction) and, between
    them, the first point beyond ``sample_factor`` metres of travel."""
    ids, previous, dist = [], None, 0.0
    for i, option in enumerate(options):
        if previous is None or option in (CHANGELANELEFT, CHANGELANERIGHT):
            keep = True
        elif option != previous and previous not in (CHANGELANELEFT, CHANGELANERIGHT):
            keep = True
        else:
            keep = dist > sample_factor or i == len(options) - 1
        if keep:
            ids.append(i)
            dist = 0.0
        else:  # the official loop adds the hop only where it keeps no point
            dist += float(np.linalg.norm(points[i] - points[i - 1]))
        previous = option
    return ids


class RoutePlanner:
    """team_code/planner.py ``RoutePlanner.run_step``: key points passed within ``min_distance`` (looking up to
    ``max_distance`` along the route) are dropped; ``step`` returns the next one and its RoadOption."""

    def __init__(
        self,
        points: np.ndarray,
        options: list[int],
        min_distance: float = MIN_DISTANCE,
        max_distance: float = MAX_DISTANCE,
    ) -> None:
        if not len(points):
            raise ValueError("the leaderboard's route (set_global_plan) is empty")
        if len(points) != len(options):
            raise ValueError(f"route: {len(points)} points but {len(options)} RoadOptions")
        self.points, self.options = np.asarray(points, np.float64), [int(o) for o in options]
        self.min_distance, self.max_distance, self.first = min_distance, max_distance, 0

    def step(self, position: np.ndarray) -> tuple[np.ndarray, int]:
        """The target point (2,) and its RoadOption, seen from ``position`` (the route's frame)."""
        route = self.points[self.first :]
        if len(route) == 1:
            return route[0], self.options[self.first]
        to_pop, farthest, travelled = 0, -np.inf, 0.0
        for i in range(1, len(route)):
            if travelled > self.max_distance:
                break
            travelled += float(np.linalg.norm(route[i] - route[i - 1]))
            distance = float(np.linalg.norm(route[i] - position))
            if farthest < distance <= self.min_distance:
                farthest, to_pop = distance, i
        self.first += min(to_pop, len(route) - 2)  # two points always stay
        return self.points[self.first + 1], self.options[self.first + 1]
