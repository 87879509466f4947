"""Matplotlib drawing helpers for robots, boxes, workspaces and time series (needs ``matplotlib``)."""

from pccjax._src.app.plotting import draw_box as draw_box
from pccjax._src.app.plotting import draw_points as draw_points
from pccjax._src.app.plotting import draw_robot as draw_robot
from pccjax._src.app.plotting import draw_scenario as draw_scenario
from pccjax._src.app.plotting import draw_sphere as draw_sphere
from pccjax._src.app.plotting import figure_3d as figure_3d
from pccjax._src.app.plotting import pyplot as pyplot
from pccjax._src.app.plotting import save_figure as save_figure
from pccjax._src.app.plotting import set_equal_3d as set_equal_3d

__all__ = ["draw_box", "draw_points", "draw_robot", "draw_scenario", "draw_sphere", "figure_3d", "pyplot",
           "save_figure", "set_equal_3d"]
