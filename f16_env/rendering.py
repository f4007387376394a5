"""Rendering of the F-16 environment: roll attitude and time traces, drawn with matplotlib."""

from __future__ import annotations

from typing import Final

import numpy as np

from f16_env.model import STATE_NAMES

__all__ = ["Renderer", "plot_episode"]

_UNITS: Final = ("rad", "rad", "rad/s", "rad/s")
_WINDOW_S: Final = 20.0  # seconds of history shown


def plot_episode(fig, times, states, measurements, references, estimates=None, title: str = "") -> None:
    """Draw an attitude indicator and four time traces into ``fig`` (a matplotlib Figure).

    Parameters
    ----------
    fig : matplotlib.figure.Figure
        Target figure (cleared first).
    times : array (T,)
        Time, s.
    states, measurements, references : arrays (T, 4)
        True state, measurement z and reference x_d.
    estimates : array (T, 4), optional
        An estimate x_hat, drawn when given.
    title : str
        Figure title.
    """
    fig.clear()
    grid = fig.add_gridspec(4, 3)
    ax_att = fig.add_subplot(grid[:, 0])
    phi = float(states[-1, 1]) if len(states) else 0.0
    beta = float(states[-1, 0]) if len(states) else 0.0
    # Attitude indicator: the horizon rolls opposite to the aircraft.
    from matplotlib.patches import Circle, Polygon

    c, s = np.cos(phi), np.sin(phi)  # rolling right tilts the horizon counter-clockwise
    ground = np.array([[-3.0, 0.0], [3.0, 0.0], [3.0, -3.0], [-3.0, -3.0]]) @ np.array([[c, s], [-s, c]])
    ax_att.set_facecolor("#4a90d9")  # sky
    dial = Circle((0, 0), 1.0, fill=False, lw=2)
    ax_att.add_patch(dial)
    earth = Polygon(ground, closed=True, color="#8b5a2b")
    ax_att.add_patch(earth)
    earth.set_clip_path(dial)
    ax_att.plot([-0.5, -0.15, 0, 0.15, 0.5], [0, 0, -0.1, 0, 0], color="yellow", lw=3)
    ax_att.set_xlim(-1, 1)
    ax_att.set_ylim(-1, 1)
    ax_att.set_aspect("equal")
    ax_att.set_xticks([])
    ax_att.set_yticks([])
    ax_att.set_title(f"roll {np.degrees(phi):+.1f} deg\nsideslip {np.degrees(beta):+.1f} deg", fontsize=9)
    for i in range(4):
        ax = fig.add_subplot(grid[i, 1:])
        if len(times):
            ax.plot(times, measurements[:, i], color="0.75", lw=0.6, label="measured z")
            ax.plot(times, references[:, i], "k--", lw=1.0, label="reference")
            ax.plot(times, states[:, i], color="C0", lw=1.2, label="true x")
            if estimates is not None:
                ax.plot(times, estimates[:, i], color="C3", lw=1.0, label="estimate")
        ax.set_ylabel(f"{STATE_NAMES[i]}\n[{_UNITS[i]}]", fontsize=8)
        ax.tick_params(labelsize=7)
        if i == 0:
            ax.legend(fontsize=7, loc="upper right", ncol=4)
    fig.axes[-1].set_xlabel("time [s]", fontsize=8)
    if title:
        fig.suptitle(title, fontsize=10)


def _new_figure(mode: str):
    """A figure drawn off-screen ("rgb_array") or in a pyplot window ("human")."""
    import matplotlib

    if mode == "rgb_array":
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        fig = Figure(figsize=(8, 4.8), dpi=80)
        FigureCanvasAgg(fig)
        return fig
    import matplotlib.pyplot as plt

    if matplotlib.get_backend().lower() != "agg":
        plt.ion()
    return plt.figure(figsize=(8, 4.8), dpi=80)


class Renderer:
    """Keeps the recent history of one env and draws it.

    Parameters
    ----------
    mode : {"rgb_array", "human"}
        Return a picture, or show a window.
    fps : int
        Frames per second of the "human" window (draws are throttled to it in simulated time).
    """

    def __init__(self, mode: str, fps: int) -> None:
        self.mode = mode
        self.fps = fps
        self.fig = _new_figure(mode)
        self._last_draw = -np.inf
        self.clear()

    def __getstate__(self) -> dict:
        # A figure does not survive pickling with its canvas: a restored renderer draws a new one.
        return {key: value for key, value in self.__dict__.items() if key != "fig"}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self.fig = _new_figure(self.mode)

    def clear(self) -> None:
        """Forget the history (called at reset)."""
        self.times: list[float] = []
        self.rows: list[np.ndarray] = []
        self._last_draw = -np.inf

    def record(self, t: float, x: np.ndarray, z: np.ndarray, x_ref: np.ndarray) -> None:
        """Append one sample; history older than the window is dropped."""
        self.times.append(t)
        self.rows.append(np.concatenate([x, z, x_ref]))
        while self.times and self.times[0] < t - _WINDOW_S:
            self.times.pop(0)
            self.rows.pop(0)

    def draw(self) -> np.ndarray | None:
        """Draw the history; return an RGB array (rgb_array mode) or update the window."""
        if self.mode == "human" and self.times and self.times[-1] - self._last_draw < 1.0 / self.fps:
            return None
        rows = np.array(self.rows) if self.rows else np.zeros((0, 12))
        times = np.array(self.times)
        plot_episode(self.fig, times, rows[:, 0:4], rows[:, 4:8], rows[:, 8:12], title="F16Lateral-v0")
        self.fig.tight_layout()
        self.fig.canvas.draw()
        if self.times:
            self._last_draw = self.times[-1]
        if self.mode == "rgb_array":
            return np.asarray(self.fig.canvas.buffer_rgba())[:, :, :3].copy()
        import matplotlib.pyplot as plt

        plt.pause(0.001)
        return None

    def close(self) -> None:
        """Release the figure."""
        if self.mode == "human":
            import matplotlib.pyplot as plt

            plt.close(self.fig)
