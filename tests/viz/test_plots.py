import numpy as np
from matplotlib.figure import Figure

from viz.plots import MODE_COLOURS, _modes_path


def test_mode_path_is_one_line_per_run_of_a_mode():
    xy = np.column_stack([np.arange(6.0), np.zeros(6)])
    modes = ["GRAPH", "GRAPH", "GRAPH", "EKF", "EKF", "GRAPH"]
    ax = Figure().subplots()
    _modes_path(ax, xy, modes)
    lines = ax.get_lines()
    assert [line.get_color() for line in lines] == [
        MODE_COLOURS["GRAPH"], MODE_COLOURS["EKF"], MODE_COLOURS["GRAPH"]
    ]  # fmt: skip
    # Each run starts at the last point of the one before: the path has no gaps.
    assert [list(line.get_xdata()) for line in lines] == [[0, 1, 2], [2, 3, 4], [4, 5]]
    assert [line.get_label() for line in lines][:2] == ["estimate (GRAPH)", "estimate (EKF)"]
