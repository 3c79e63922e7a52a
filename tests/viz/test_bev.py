"""The BEV convention: ego frame x forward drawn up, +y (left) drawn left, on every axes the helper sets up."""

import numpy as np
import pytest
from matplotlib.figure import Figure

from united.data.schema import Frame
from united.data.synthetic import World, rig_cameras, simulate
from united.data.synthetic.groundtruth import Ranges, SceneGroundTruth
from united.data.synthetic.render import SceneRenderer
from united.viz import bev
from united.viz.frame import frame_figure


@pytest.fixture(scope="module")
def scene_frame() -> Frame:
    """One synthetic frame with its images."""
    world = World(5)
    snaps = simulate(world, 3)
    cams = rig_cameras("nuscenes6", (32, 64))
    cams.images = np.stack(SceneRenderer(world.network, cams).render(snaps[0]))
    return SceneGroundTruth(world, snaps, "s", Ranges()).frame(0, cams).validate()


def _display(ax, xy: np.ndarray) -> np.ndarray:
    """Display (pixel) coordinates of ego-frame points as the helper plots them."""
    return ax.transData.transform(np.column_stack(bev.to_axes(np.asarray(xy, float).reshape(-1, 2))))


def _assert_road_view(ax) -> None:
    ego, left, ahead = _display(ax, [[0.0, 0.0], [0.0, 5.0], [10.0, 0.0]])
    assert left[0] < ego[0] and abs(left[1] - ego[1]) < 1e-6  # +y: left of the ego, level with it
    assert ahead[1] > ego[1] and abs(ahead[0] - ego[0]) < 1e-6  # +x: above the ego (display y grows upwards)


def test_left_is_drawn_left_and_forward_up():
    ax = Figure().add_subplot()
    bev.setup(ax)
    _assert_road_view(ax)
    line = bev.draw_trajectory(ax, np.array([[0.0, 6.0], [20.0, 6.0]]))  # a path 6 m to the left
    drawn = ax.transData.transform(np.column_stack(line.get_data()))
    assert (drawn[:, 0] < _display(ax, [0.0, 0.0])[0, 0]).all()
    bev.draw_boxes(ax, np.array([[10.0, 8.0, 0.8, 4.0, 2.0, 1.5, 0.0]]))  # a car ahead on the left
    corners = ax.patches[-1].get_path().vertices
    assert (ax.transData.transform(corners)[:, 0] < _display(ax, [0.0, 0.0])[0, 0]).all()


def test_shared_and_repeated_setups_keep_the_orientation():
    # toggling (invert_xaxis) on axes that share x mirrors every other call: the notebook's BEV did this
    fig = Figure()
    axes = fig.subplots(1, 2, sharex=True, sharey=True)
    for ax in [*axes, *axes]:
        bev.setup(ax, (-10.0, 30.0, -20.0, 20.0))
    for ax in axes:
        _assert_road_view(ax)


def test_frame_figure_titles_cameras_by_name_and_draws_the_bev(scene_frame: Frame):
    fig = frame_figure(scene_frame)
    titles = [ax.get_title() for ax in fig.axes]
    assert titles[: len(scene_frame.cameras.names)] == list(scene_frame.cameras.names)
    bev_ax = fig.axes[-1]
    assert bev_ax.get_xlim()[0] > bev_ax.get_xlim()[1]  # +y on the left
    _assert_road_view(bev_ax)
