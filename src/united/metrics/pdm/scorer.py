"""PDM score: NAVSIM v1 PDMS and NAVSIM v2 EPDMS (navsim pdm/scoring/pdm_scorer.py).

Pipeline per scene: interpolate the 8 poses to 41 states at 10 Hz, simulate [PDM-Closed reference, agent]
with the LQR tracker + bicycle model, score both (the reference normalises ego progress), keep the agent."""

from __future__ import annotations

import multiprocessing as mp
import os
from dataclasses import asdict, dataclass, field

import numpy as np
import shapely

from ...data.geometry import wrap_angle
from .comfort import V1_WINDOWS, V2_WINDOWS, comfort_checks, two_frame_comfort
from .common import DT, NUM_POSES, STATE_DIM, STOPPED_SPEED
from .common import StateIndex as S
from .geometry import CENTER, FRONT_LEFT, FRONT_RIGHT, OccupancyMap, box_coords, ego_coords
from .reference import Forecast, pdm_closed_reference
from .scenario import PDMScenario, Tracks
from .simulation import interpolate_trajectory, simulate

VERSIONS = ("v1", "v2")
TTC_OFFSETS = np.arange(0, 10, 3)  # projections 0, 0.3, 0.6, 0.9 s ahead
TTC_STOPPED_SPEED = 5e-3
PROGRESS_THRESHOLD = 5.0  # m
DDC_HORIZON, DDC_COMPLIANCE, DDC_VIOLATION = 10, 2.0, 6.0  # steps, m, m
LK_DEVIATION, LK_STEPS = 0.5, 20  # m, consecutive steps (2 s)
AHEAD, BEHIND = np.deg2rad(30.0), np.deg2rad(150.0)
MULTIPLIERS = {"v1": ("nc", "dac"), "v2": ("nc", "dac", "ddc", "tlc")}
WEIGHTS = {
    "v1": {"ep": 5.0, "ttc": 5.0, "comfort": 2.0},
    "v2": {"ep": 5.0, "ttc": 5.0, "lk": 2.0, "hc": 2.0, "ec": 2.0},
}
HUMAN_FILTERED = ("nc", "dac", "ddc", "tlc", "ttc", "ep", "lk", "hc")  # EC is injected after the filter


@dataclass
class PDMResult:
    """Per-sample sub-scores; NaN where a metric is not part of the version (or EC lacks a previous frame)."""

    token: str
    version: str
    score: float
    nc: float
    dac: float
    ddc: float
    ttc: float
    ep: float
    progress: float  # raw ego progress along the route centerline [m]
    reference_progress: float  # raw progress of the simulated PDM-Closed reference (EP's normaliser) [m]
    comfort: float = float("nan")
    tlc: float = float("nan")
    lk: float = float("nan")
    hc: float = float("nan")
    ec: float = float("nan")
    notes: tuple[str, ...] = field(default=())

    def as_dict(self) -> dict:
        return asdict(self)

    @staticmethod
    def metric_names(version: str) -> tuple[str, ...]:
        """The score and sub-score columns of a version, in reporting order."""
        extra = ("comfort",) if version == "v1" else ("tlc", "lk", "hc", "ec")
        return ("score", "nc", "dac", "ddc", "ttc", "ep", *extra)


@dataclass
class _Objects:
    """Occupancy of one time step with the per-object attributes the collision logic reads."""

    occupancy: OccupancyMap
    centre: np.ndarray  # (M, 2)
    speed: np.ndarray  # (M,)
    is_agent: np.ndarray  # (M,)


class World:
    """Static map layers and per-step object occupancy of one scene."""

    def __init__(
        self,
        scenario: PDMScenario,
        tracks: Tracks,
        collided: frozenset[str] = frozenset(),
        red_light_active: np.ndarray | None = None,
    ):
        layer = scenario.polygons.get
        self.collided = collided  # PDMObservation.collided_track_ids: ignored by NC and TTC from the start
        self.lanes = _polygon_map([*layer("lane", []), *layer("lane_connector", [])])
        self.drivable = _polygon_map([*layer("drivable_area", []), *layer("intersection", []), *layer("carpark", [])])
        self.intersections = _polygon_map(layer("intersection", []))
        self.route = _polygon_map(scenario.route_lanes)
        self.red_lights = _polygon_map(scenario.red_lights)
        # (S, R) which red connector is red at each step; default the logged schedule
        self.red_light_active = scenario.red_light_active if red_light_active is None else red_light_active
        self.centerline = shapely.LineString(scenario.centerline)
        seen = np.isfinite(tracks.boxes[..., 0])
        # navsim classifies collisions with the object as first observed (unique_objects): its speed then
        first_speed = tracks.speed[seen.argmax(0), np.arange(seen.shape[1])] if seen.size else np.zeros(0)
        self.steps = [self._objects(tracks, t, first_speed) for t in range(tracks.boxes.shape[0])]

    @staticmethod
    def _objects(tracks: Tracks, t: int, first_speed: np.ndarray) -> _Objects:
        cols = np.flatnonzero(np.isfinite(tracks.boxes[t, :, 0]))
        x, y, yaw, length, width = tracks.boxes[t, cols].T
        polys = shapely.polygons(box_coords(x, y, yaw, length, width))
        return _Objects(
            OccupancyMap([tracks.tokens[c] for c in cols], polys),
            np.stack([x, y], -1),
            first_speed[cols],
            tracks.is_agent[cols],
        )


def _polygon_map(polygons: list[np.ndarray]) -> OccupancyMap:
    return OccupancyMap([str(i) for i in range(len(polygons))], [shapely.Polygon(p) for p in polygons])


@dataclass
class _Ego:
    """Ego footprints and map areas of (N, T) simulated states."""

    states: np.ndarray  # (N, T, 11)
    coords: np.ndarray  # (N, T, 5, 2)
    polygons: np.ndarray  # (N, T)
    multiple_lanes: np.ndarray  # (N, T) bool
    non_drivable: np.ndarray
    oncoming: np.ndarray  # centre on no route lane
    centre_in_intersection: np.ndarray
    rear_axle_in_intersection: np.ndarray

    @classmethod
    def build(cls, states: np.ndarray, world: World) -> _Ego:
        coords = ego_coords(states)
        n, t = coords.shape[:2]
        lanes = world.lanes.points_in(coords.reshape(-1, 2)).reshape(n, t, 5, -1)[:, :, :4]  # (N, T, 4, P)
        drivable = world.drivable.points_in(coords[:, :, :4].reshape(-1, 2)).reshape(n, t, 4, -1)
        centre = coords[:, :, CENTER].reshape(-1, 2)
        rear_axle = states[..., :2].reshape(-1, 2)
        return cls(
            states=states,
            coords=coords,
            polygons=shapely.polygons(coords[:, :, :4]),
            multiple_lanes=(lanes.any(2).sum(-1) > 1) & ~lanes.all(2).any(-1),
            non_drivable=~drivable.any(-1).all(-1),
            oncoming=~world.route.points_in(centre).any(-1).reshape(n, t),
            centre_in_intersection=world.intersections.points_in(centre).any(-1).reshape(n, t),
            rear_axle_in_intersection=world.intersections.points_in(rear_axle).any(-1).reshape(n, t),
        )

    @property
    def speed(self) -> np.ndarray:
        return np.hypot(self.states[..., S.VELOCITY_X], self.states[..., S.VELOCITY_Y])

    def relative_angle(self, i: int, t: int, point: np.ndarray) -> float:
        """|angle| between ego heading and the direction from the rear axle to ``point``."""
        x, y, h = self.states[i, t, :3]
        return abs(float(wrap_angle(h - np.arctan2(point[1] - y, point[0] - x))))


def _no_at_fault_collision(ego: _Ego, world: World) -> tuple[np.ndarray, list[set[str]]]:
    """NC per proposal, and the tokens of non-at-fault hits (ignored afterwards, also by TTC)."""
    n, steps = ego.polygons.shape
    score, ignored = np.ones(n), [set(world.collided) for _ in range(n)]
    for t in range(steps):
        obj = world.steps[t]
        for i, j in zip(*obj.occupancy.query(ego.polygons[:, t])):
            token = obj.occupancy.tokens[j]
            if token in ignored[i]:
                continue
            kind = _collision_type(ego, i, t, obj, j)
            at_fault = kind in ("active_front", "stopped_track") or (
                kind == "active_lateral" and (ego.multiple_lanes[i, t] or ego.non_drivable[i, t])
            )
            if at_fault:
                score[i] = min(score[i], 0.0 if obj.is_agent[j] else 0.5)
            else:
                ignored[i].add(token)
    return score, ignored


def _collision_type(ego: _Ego, i: int, t: int, obj: _Objects, j: int) -> str:
    if ego.speed[i, t] <= STOPPED_SPEED:
        return "stopped_ego"
    if not obj.is_agent[j] or obj.speed[j] <= STOPPED_SPEED:
        return "stopped_track"
    if ego.relative_angle(i, t, obj.centre[j]) > BEHIND:
        return "active_rear"
    bumper = shapely.LineString(ego.coords[i, t, [FRONT_LEFT, FRONT_RIGHT]])
    if bumper.intersects(obj.occupancy.polygons[j]):
        return "active_front"
    return "active_lateral"


def _time_to_collision(ego: _Ego, world: World, steps: int) -> np.ndarray:
    """TTC: the footprint projected 0/0.3/0.6/0.9 s ahead at constant speed must not hit what is ahead. Its
    ignored objects start from the observation's collided ones, not from NC's (navsim _calculate_ttc)."""
    speed, heading = ego.speed, ego.states[..., S.HEADING]
    shift = np.stack([np.cos(heading), np.sin(heading)], -1) * speed[..., None]  # (N, T, 2) m/s
    offsets = TTC_OFFSETS * DT
    moved = ego.coords[:, :, None, :4] + shift[:, :, None, None] * offsets[None, None, :, None, None]
    polygons = shapely.polygons(moved)  # (N, T, 4)
    ignored = [set(world.collided) for _ in range(len(polygons))]
    ttc = np.ones(len(polygons))
    for t in range(steps):
        for k, dk in enumerate(TTC_OFFSETS):
            obj = world.steps[t + dk]
            for i, j in zip(*obj.occupancy.query(polygons[:, t, k])):
                token = obj.occupancy.tokens[j]
                if ttc[i] == 0.0 or token in ignored[i] or speed[i, t] < TTC_STOPPED_SPEED:
                    continue
                angle = ego.relative_angle(i, t, obj.centre[j])
                risky_area = ego.multiple_lanes[i, t] or ego.non_drivable[i, t] or ego.rear_axle_in_intersection[i, t]
                if angle < AHEAD or (risky_area and angle <= BEHIND):
                    ttc[i] = 0.0
                else:
                    ignored[i].add(token)
    return ttc


def _driving_direction(ego: _Ego, version: str) -> np.ndarray:
    """DDC: max progress against traffic within any 1 s window."""
    centre = ego.coords[:, :, CENTER]
    step = np.concatenate([np.zeros((len(centre), 1)), np.linalg.norm(np.diff(centre, axis=1), axis=-1)], 1)
    against = ego.oncoming & ~ego.centre_in_intersection if version == "v2" else ego.oncoming
    cum = np.cumsum(np.where(against, step, 0.0), 1)
    lagged = np.concatenate([np.zeros((len(cum), DDC_HORIZON + 1)), cum[:, : -DDC_HORIZON - 1]], 1)
    worst = (cum - lagged).max(1)  # sums over [t - horizon, t]
    return np.where(worst < DDC_COMPLIANCE, 1.0, np.where(worst < DDC_VIOLATION, 0.5, 0.0))


def _traffic_light(ego: _Ego, world: World) -> np.ndarray:
    """TLC: the footprint must never touch a red on-route lane connector."""
    n, steps = ego.polygons.shape
    hits = world.red_lights.query(ego.polygons.reshape(-1))
    crossed = np.zeros(n, bool)
    for flat, r in zip(*hits):
        i, t = divmod(int(flat), steps)
        crossed[i] |= bool(world.red_light_active[t, r])
    return (~crossed).astype(float)


def _lane_keeping(ego: _Ego, world: World) -> np.ndarray:
    """LK: 0 after 2 s in a row more than 0.5 m off the centerline (intersections neither count nor reset)."""
    deviation = shapely.distance(world.centerline, shapely.points(ego.coords[:, :, CENTER]))  # (N, T)
    lk = np.ones(len(deviation))
    for i in range(len(deviation)):
        run = 0
        for t in range(deviation.shape[1]):
            if ego.centre_in_intersection[i, t]:
                continue
            run = run + 1 if deviation[i, t] > LK_DEVIATION else 0
            if run >= LK_STEPS:
                lk[i] = 0.0
                break
    return lk


def _progress(ego: _Ego, world: World) -> np.ndarray:
    centre = ego.coords[:, :, CENTER]
    start, end = (shapely.line_locate_point(world.centerline, shapely.points(centre[:, k])) for k in (0, -1))
    return np.clip(end - start, 0.0, None)


def _comfort(states: np.ndarray, version: str, history: np.ndarray | None) -> np.ndarray:
    if version == "v1":
        return comfort_checks(states, V1_WINDOWS).all(-1).astype(float)
    if history is None or not len(history):  # HC is 1 without a past trajectory
        return np.ones(len(states))
    full = np.concatenate([np.broadcast_to(history, (len(states), *history.shape)), states], 1)
    return comfort_checks(full, V2_WINDOWS).all(-1).astype(float)


def score_proposals(
    states: np.ndarray, world: World, version: str, history: np.ndarray | None = None
) -> dict[str, np.ndarray]:
    """Score (N, 41, 11) simulated proposals jointly (EP is normalised by the best of them) -> columns (N,)."""
    ego = _Ego.build(states, world)
    nc, _ = _no_at_fault_collision(ego, world)
    ttc_steps = states.shape[1] if version == "v1" else states.shape[1] - int(TTC_OFFSETS[-1])
    cols = {
        "nc": nc,
        "dac": (~ego.non_drivable.any(1)).astype(float),
        "ddc": _driving_direction(ego, version),
        "ttc": _time_to_collision(ego, world, ttc_steps),
        "progress": _progress(ego, world),
    }
    if version == "v1":
        cols["comfort"] = _comfort(states, version, None)
    else:
        cols.update(tlc=_traffic_light(ego, world), lk=_lane_keeping(ego, world), hc=_comfort(states, version, history))
    cols["ep"] = normalised_progress(cols, version)
    cols["score"] = combine(cols, version)
    return cols


def normalised_progress(cols: dict[str, np.ndarray], version: str) -> np.ndarray:
    multi = np.prod([cols[k] for k in MULTIPLIERS[version]], 0)
    masked = cols["progress"] * multi
    best = masked.max()
    if best > PROGRESS_THRESHOLD:
        return masked / best if version == "v1" else np.clip(cols["progress"] / best, 0.0, 1.0)
    return np.where(multi == 0.0, 0.0, 1.0) if version == "v1" else np.ones_like(multi)


def combine(cols: dict, version: str) -> np.ndarray:
    """multipliers x weighted mean; a NaN weighted metric (EC without a previous frame) drops out with its weight."""
    multi = np.prod([np.asarray(cols[k], float) for k in MULTIPLIERS[version]], 0)
    num = den = 0.0
    for k, w in WEIGHTS[version].items():
        v = np.asarray(cols.get(k, np.nan), float)
        num = num + np.where(np.isnan(v), 0.0, w * v)
        den = den + np.where(np.isnan(v), 0.0, w)
    return multi * num / den


class PDMScorer:
    """``PDMScorer("v1").score(scenario, trajectory)`` -> PDMResult with PDMS; ``"v2"`` gives EPDMS."""

    def __init__(self, version: str = "v1", human_filter: bool = True):
        if version not in VERSIONS:
            raise ValueError(f"PDMScorer: unknown version {version!r}, expected one of {VERSIONS}")
        self.version, self.human_filter = version, human_filter
        self.steps = NUM_POSES + 1

    def score(
        self, scenario: PDMScenario, trajectory: np.ndarray, previous: tuple[PDMScenario, np.ndarray] | None = None
    ) -> PDMResult:
        """Score an (8, 3) trajectory; ``previous`` = (scenario, trajectory) of the frame 0.5 s earlier (v2 EC)."""
        tracks = scenario.tracks if self.version == "v1" else _log_replay(scenario.tracks, self.steps)
        world = World(scenario, tracks)
        reference = self.reference(scenario)
        agent = interpolate_trajectory(trajectory, scenario.ego)
        sims = simulate(np.stack([reference, agent]), scenario.ego)
        scored = score_proposals(sims, world, self.version, scenario.human_history)
        cols = {k: float(v[1]) for k, v in scored.items()}
        cols["reference_progress"] = float(scored["progress"][0])
        if self.version == "v2":
            if self.human_filter:
                self._filter_by_human(cols, scenario, world)
            cols["ec"] = self._two_frame(sims[1], previous, scenario)
            cols["score"] = float(combine(cols, self.version))
        return PDMResult(token=scenario.token, version=self.version, notes=scenario.notes, **cols)

    def reference(self, scenario: PDMScenario) -> np.ndarray:
        """(41, 11) IDM states of PDM-Closed's best proposal, ranked by the planner's own PDMScorer on the simulation
        against the constant-velocity forecast: the v1 score in v1 (navsim v1.1), in v2 navsim main's score without
        EC (TLC, LK; HC is 1 without a past trajectory) with the red lights of t=0 held (the planner's observation)."""

        def rank(proposals: np.ndarray, fc: Forecast) -> np.ndarray:
            red_now = np.broadcast_to(scenario.red_light_active[:1], (fc.polygons.shape[0], len(scenario.red_lights)))
            world = World(scenario, fc.boxes, frozenset(t for t, c in zip(fc.tokens, fc.collided) if c), red_now)
            return score_proposals(simulate(proposals, scenario.ego), world, self.version)["score"]

        return pdm_closed_reference(scenario, rank)

    def _filter_by_human(self, cols: dict, scenario: PDMScenario, world: World) -> None:
        """False-positive filter: a metric the logged human fails is set to 1 for the agent."""
        human = simulate(interpolate_trajectory(scenario.human_trajectory, scenario.ego)[None], scenario.ego)
        human_cols = score_proposals(human, world, self.version, history=None)
        for k in HUMAN_FILTERED:
            if human_cols[k][0] == 0.0:
                cols[k] = 1.0

    @staticmethod
    def _two_frame(
        current: np.ndarray, previous: tuple[PDMScenario, np.ndarray] | None, scenario: PDMScenario
    ) -> float:
        if previous is None:
            return float("nan")
        prev_scenario, prev_trajectory = previous
        prev = simulate(interpolate_trajectory(prev_trajectory, prev_scenario.ego)[None], prev_scenario.ego)
        delta = scenario.timestamp - prev_scenario.timestamp
        return float(two_frame_comfort(current[None], prev, delta)[0])


def _log_replay(tracks: Tracks, steps: int) -> Tracks:
    """The v2 scorer's observation (navsim main LogReplayTrafficAgents.simulate_environment): the cached 0..4 s, without
    the objects whose box overlaps the ego at t=0 (removed from every step; nothing else counts as collided before)."""
    now = np.flatnonzero(np.isfinite(tracks.boxes[0, :, 0]))
    ego = shapely.Polygon(ego_coords(np.zeros(STATE_DIM))[:4])
    overlapping = now[shapely.intersects(shapely.polygons(box_coords(*tracks.boxes[0, now].T)), ego)]
    keep = np.setdiff1d(np.arange(len(tracks.tokens)), overlapping)
    labels = None if tracks.labels is None else tracks.labels[keep]
    return Tracks(
        [tracks.tokens[k] for k in keep],
        tracks.boxes[:steps, keep],
        tracks.speed[:steps, keep],
        tracks.is_agent[keep],
        None if tracks.reversing is None else tracks.reversing[keep],
        labels,
    )


def _score_item(args: tuple) -> PDMResult:
    version, human_filter, item = args
    return PDMScorer(version, human_filter).score(*item)


def resolve_workers(workers: int) -> int:
    """``workers`` processes; 0 means one per core of this machine."""
    if workers < 0:
        raise ValueError(f"PDM scoring: workers must be >= 0 (0 = one per core), got {workers}")
    return workers or os.cpu_count() or 1


def score_many(items: list[tuple], version: str = "v1", workers: int = 1, human_filter: bool = True) -> list[PDMResult]:
    """Score (scenario, trajectory[, previous]) items, in parallel processes when workers > 1 (0: every core)."""
    jobs = [(version, human_filter, item) for item in items]
    workers = min(resolve_workers(workers), max(len(jobs), 1))
    if workers <= 1:
        return [_score_item(j) for j in jobs]
    with mp.get_context("fork").Pool(workers) as pool:
        return pool.map(_score_item, jobs, chunksize=max(1, len(jobs) // (4 * workers)))


def mean_scores(results: list[PDMResult]) -> dict[str, float]:
    """Dataset means over samples (the 'average' row of run_pdm_score); NaN entries are skipped."""
    if not results:
        raise ValueError("mean_scores: no results")
    names = PDMResult.metric_names(results[0].version)
    columns = {k: np.array([getattr(r, k) for r in results], float) for k in names}
    return {k: float(v[~np.isnan(v)].mean()) if (~np.isnan(v)).any() else float("nan") for k, v in columns.items()}


__all__ = [
    "PDMResult",
    "PDMScorer",
    "World",
    "score_proposals",
    "combine",
    "resolve_workers",
    "score_many",
    "mean_scores",
]
