"""A GIF per driven route: the cameras the planner saw beside a bird's-eye view (ego-centred, heading up) of
the lanes, the route, the traffic, the plan and the infractions so far (OpenCV drawing, PIL's GIF writer)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
from PIL import Image

from united.closedloop.controller import Plan, to_local, to_world
from united.closedloop.infractions import Event
from united.closedloop.routes import Route
from united.data.geometry import box_polygon_xy
from united.data.synthetic.world import World

BEV_PX, BEV_RANGE = 192, 40.0  # pixels, metres from the ego to the panel's edge
LANE, ROUTE, EGO, PLAN, VEHICLE, WALKER, STATIC, EVENT = (
    (90, 90, 90),
    (60, 110, 200),
    (40, 200, 70),
    (230, 40, 200),
    (235, 140, 30),
    (240, 230, 60),
    (150, 150, 150),
    (255, 40, 40),
)


class RouteVideo:
    def __init__(self, world: World, route: Route, camera_scale: int = 1) -> None:
        self.lanes = [lane.points for lane in world.network.lanes.values()]
        self.route, self.scale, self.frames = route, camera_scale, []

    def _px(self, xy_world: np.ndarray, pose: np.ndarray) -> np.ndarray:
        """World points -> BEV pixels (ego at the centre, its heading up, left to the left)."""
        local = to_local(xy_world, pose)
        k = BEV_PX / (2 * BEV_RANGE)
        return np.stack([BEV_PX / 2 - local[:, 1] * k, BEV_PX / 2 - local[:, 0] * k], -1).round().astype(np.int32)

    def _bev(self, world: World, plan: Plan | None, events: list[Event]) -> np.ndarray:
        pose = world.ego_pose
        img = np.full((BEV_PX, BEV_PX, 3), 30, np.uint8)
        cv2.polylines(img, [self._px(p, pose) for p in self.lanes], False, LANE, 1)
        cv2.polylines(img, [self._px(self.route.points, pose)], False, ROUTE, 2)
        fleet = world.fleet
        layers = [
            (fleet.boxes()[1:], VEHICLE),
            (np.array([p.box() for p in world.pedestrians]).reshape(-1, 7), WALKER),
            (np.array([s.box() for s in world.statics]).reshape(-1, 7), STATIC),
            (world.ego_box()[None], EGO),
        ]
        for boxes, colour in layers:
            if len(boxes):
                cv2.fillPoly(img, [self._px(c, pose) for c in box_polygon_xy(boxes)], colour)
        if plan is not None:
            cv2.polylines(img, [self._px(to_world(plan.aim_points(), self.plan_pose), pose)], False, PLAN, 2)
        for e in events:
            x, y = self._px(e.location[None], pose)[0]
            cv2.drawMarker(img, (int(x), int(y)), EVENT, cv2.MARKER_TILTED_CROSS, 14, 2)
        return img

    def add(
        self,
        images: np.ndarray | None,
        world: World,
        plan: Plan | None,
        plan_pose: np.ndarray,
        events: list[Event],
        completion: float,
    ) -> None:
        self.plan_pose = plan_pose
        bev = self._bev(world, plan, events)
        text = f"t={world.time:5.1f}s v={world.ego_v:4.1f}m/s RC={completion:5.1f}% inf={len(events)}"
        cv2.putText(bev, text, (4, BEV_PX - 6), cv2.FONT_HERSHEY_SIMPLEX, 0.28, (255, 255, 255), 1, cv2.LINE_AA)
        if images is None:
            self.frames.append(bev)
            return
        v, h, w = images.shape[:3]
        cols = (v + 1) // 2
        grid = np.zeros((2 * h, cols * w, 3), np.uint8)
        for i, im in enumerate(images):
            grid[(i // cols) * h : (i // cols + 1) * h, (i % cols) * w : (i % cols + 1) * w] = im
        grid = cv2.resize(grid, None, fx=self.scale, fy=self.scale, interpolation=cv2.INTER_NEAREST)
        height = max(grid.shape[0], BEV_PX)
        canvas = np.zeros((height, grid.shape[1] + BEV_PX, 3), np.uint8)
        canvas[: grid.shape[0], : grid.shape[1]] = grid
        canvas[:BEV_PX, grid.shape[1] :] = bev
        self.frames.append(canvas)

    def save(self, path: str | Path, frame_ms: int = 500) -> Path:
        if not self.frames:
            raise ValueError(f"no frame to write to {path}")
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        first, *rest = [Image.fromarray(f) for f in self.frames]
        first.save(path, save_all=True, append_images=rest, duration=frame_ms, loop=0, optimize=False)
        return path
