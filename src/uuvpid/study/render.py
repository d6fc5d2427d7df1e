"""One renderer of a vehicle episode: the animation (`uuvpid.study.animate`) and the gymnasium
environment's ``rgb_array`` frames (`uuvpid.interop.envs.setpoint`) both draw with `SceneRenderer`.

What a frame shows, for one or several tracks (one controller each, on the same episode):

- a 3-D view: the vehicle as a box spanning its thrusters, with its body axes (x forward red, y
  starboard green, z down blue), each thruster's force command as a segment from the thruster
  along its axis (length proportional to f / f_limit, red when the command saturates), the trail
  and the set-point eta_d = 0 (a black cross);
- NED views: north-east from above and north-depth from the side, depth increasing downwards;
- the six errors e = eta_d - eta and V(t) up to the current time.

The 3-D axes plot (east, north, depth) with the depth axis inverted: NED is right-handed, and
matplotlib draws right-handed frames with z up, so (east, north, up) is the frame that is seen
unmirrored (docs/vehicle_model.md §2: eta = [x north, y east, z down, phi, theta, psi]).

Pure matplotlib (a `Figure` on an Agg canvas, no pyplot) and numpy: no numba.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["SATURATED_COLOR", "Hull", "SceneRenderer", "Track", "rotation"]

SATURATED_COLOR = "#d40000"
_THRUST_COLOR = "0.2"
_AXIS_COLORS = ("#d62728", "#2ca02c", "#1f77b4")
_DOF = ("x [m]", "y [m]", "z [m]", "φ [deg]", "θ [deg]", "ψ [deg]")
_SAT_TOL = 1e-3  # a command within 0.1 % of its limit counts as saturated (float32 storage)


def rotation(eta: np.ndarray) -> np.ndarray:
    """Body-to-NED rotation R(phi, theta, psi) = Rz(psi) Ry(theta) Rx(phi), (3, 3)
    (docs/vehicle_model.md §2)."""
    phi, th, psi = (float(v) for v in eta[3:6])
    cf, sf, ct, st, cp, sp = np.cos(phi), np.sin(phi), np.cos(th), np.sin(th), np.cos(psi), np.sin(psi)
    return np.array(
        [
            [cp * ct, -sp * cf + cp * st * sf, sp * sf + cp * cf * st],
            [sp * ct, cp * cf + sf * st * sp, -cp * sf + st * sp * cf],
            [-st, ct * sf, ct * cf],
        ]
    )


@dataclass(frozen=True)
class Hull:
    """What is drawn of a vehicle: a box of half-extents ``half`` (3,) [m] about the body origin
    and its thrusters (positions, axes (n, 3) in body FRD, force limits (n,) [N])."""

    name: str
    half: np.ndarray
    positions: np.ndarray
    axes: np.ndarray
    f_max: np.ndarray
    f_rev: np.ndarray

    @classmethod
    def from_vehicle(cls, vehicle) -> Hull:
        """The box spans the thrusters (vehicle files give no hull size), 15 % larger, each half
        at least 30 % of the largest so that flat thruster layouts still read as a body."""
        th = vehicle.thrusters
        pos = np.array([t.position for t in th], dtype=float).reshape(-1, 3)
        ax = np.array([t.axis for t in th], dtype=float).reshape(-1, 3)
        half = 1.15 * np.max(np.abs(pos), axis=0) if len(th) else np.array([1.0, 0.6, 0.5])
        half = np.maximum(half, 0.3 * half.max())
        return cls(
            name=str(vehicle.name),
            half=half,
            positions=pos,
            axes=ax,
            f_max=np.asarray(vehicle.max_thrust, dtype=float),
            f_rev=np.asarray(vehicle.max_thrust_reverse, dtype=float),
        )

    @property
    def size(self) -> float:
        """The largest half-extent [m]: the scale of the axes and thrust segments."""
        return float(self.half.max())

    def faces(self, eta: np.ndarray) -> np.ndarray:
        """The box's six faces in NED, (6, 4, 3)."""
        s = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)
        v = eta[:3] + (s * self.half) @ rotation(eta).T
        quads = ((0, 1, 3, 2), (4, 5, 7, 6), (0, 1, 5, 4), (2, 3, 7, 6), (0, 2, 6, 4), (1, 3, 7, 5))
        return v[np.array(quads)]

    def body_axes(self, eta: np.ndarray) -> np.ndarray:
        """Segments of the body x, y, z axes from the origin, (3, 2, 3) in NED."""
        R = rotation(eta)
        ends = eta[:3] + 1.6 * self.half[:, None] * R.T  # row i: origin + 1.6 half_i * (axis i)
        return np.stack([np.broadcast_to(eta[:3], (3, 3)), ends], axis=1)

    def thrusts(self, eta: np.ndarray, force: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """Thrust segments (n, 2, 3) in NED (from the thruster along f * axis, a full-scale command
        as long as the hull's largest half-extent) and which commands saturate (n,) bool."""
        n = self.positions.shape[0]
        f = np.zeros(n) if force is None else np.nan_to_num(np.asarray(force, dtype=float))
        lim = np.where(f >= 0, self.f_max, self.f_rev)
        frac = np.divide(f, lim, out=np.zeros(n), where=lim > 0)
        R = rotation(eta)
        start = eta[:3] + self.positions @ R.T
        end = start + (self.size * frac[:, None] * self.axes) @ R.T
        return np.stack([start, end], axis=1), np.abs(frac) >= 1.0 - _SAT_TOL


@dataclass
class Track:
    """One controller's episode: ``eta`` (T + 1, 6) true poses, ``thrust`` (T, n) force commands
    [N] and ``V`` (T,) (either may be None), drawn in ``color`` and named ``label``."""

    label: str
    color: str
    eta: np.ndarray
    thrust: np.ndarray | None = None
    V: np.ndarray | None = None


def _enu(p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """NED points (..., 3) as the (east, north, depth) coordinates of the 3-D axes."""
    return p[..., 1], p[..., 0], p[..., 2]


class SceneRenderer:
    """A figure of `Track` s redrawn at any step: `draw` (k) then `rgb` (the frame).

    Parameters
    ----------
    hull : Hull
    tracks : list of Track
        Their axis limits are set from their whole ``eta``, so an animation's view stays still.
    dt : float
        Control period [s] (time axes).
    layout : ``"overlay"`` or ``"side"``
        All vehicles in one 3-D view, or one 3-D view per track.
    size : (width, height) in pixels; dpi : int
    title : str
        Prefix of the frame title (the time is appended).
    """

    def __init__(self, hull: Hull, tracks: list[Track], *, dt: float, layout: str = "overlay",
                 size: tuple[int, int] = (960, 540), dpi: int = 80, title: str = ""):  # fmt: skip
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        if layout not in ("overlay", "side"):
            raise ValueError(f"layout: expected 'overlay' or 'side', got {layout!r}")
        if not tracks:
            raise ValueError("tracks: expected at least one track")
        self.hull, self.dt, self.prefix = hull, float(dt), title
        self.fig = Figure(figsize=(size[0] / dpi, size[1] / dpi), dpi=dpi)
        self.canvas = FigureCanvasAgg(self.fig)
        small = size[1] < 400
        self._fs = 6 if small else 8
        n3d = len(tracks) if layout == "side" else 1
        has_V = any(t.V is not None for t in tracks)
        outer = self.fig.add_gridspec(1, 3, width_ratios=[1.7 * n3d, 0.9, 1.4], left=0.0, right=0.99,
                                      bottom=0.08, top=0.9, wspace=0.25)  # fmt: skip
        g3 = outer[0].subgridspec(1, n3d, wspace=0.0)
        self.scenes = [self.fig.add_subplot(g3[i], projection="3d") for i in range(n3d)]
        gn = outer[1].subgridspec(2, 1, hspace=0.45)
        self.top, self.side = self.fig.add_subplot(gn[0]), self.fig.add_subplot(gn[1])
        ge = outer[2].subgridspec(4 if has_V else 3, 2, hspace=0.55, wspace=0.45)
        self.err = [self.fig.add_subplot(ge[i % 3, i // 3]) for i in range(6)]
        self.vax = self.fig.add_subplot(ge[3, :]) if has_V else None
        self.title = self.fig.suptitle("", fontsize=self._fs + 2)
        self.tracks: list[Track] = []
        self.artists: list[dict] = []
        self._setup_axes()
        self.set_tracks(tracks)

    # -- construction ---------------------------------------------------------------------------

    def _setup_axes(self) -> None:
        fs = self._fs
        for ax in self.scenes:
            ax.set_xlabel("east [m]", fontsize=fs, labelpad=-4)
            ax.set_ylabel("north [m]", fontsize=fs, labelpad=-4)
            ax.set_zlabel("depth [m] (down)", fontsize=fs, labelpad=-4)
            ax.tick_params(labelsize=fs - 1, pad=-2)
            ax.plot([0], [0], [0], "x", color="k", ms=8, mew=2, zorder=10)
            ax.view_init(elev=22, azim=-125)
        self.top.set_title("NED from above", fontsize=fs)
        self.top.set_xlabel("east [m]", fontsize=fs, labelpad=1)
        self.top.set_ylabel("north [m]", fontsize=fs, labelpad=1)
        self.side.set_title("NED from the side", fontsize=fs)
        self.side.set_xlabel("north [m]", fontsize=fs, labelpad=1)
        self.side.set_ylabel("depth [m]", fontsize=fs, labelpad=1)
        for ax in (self.top, self.side):
            ax.plot([0], [0], "x", color="k", ms=7, mew=1.5, zorder=10)
            ax.set_aspect("equal", adjustable="box")
        for ax, name in zip(self.err, _DOF):
            ax.axhline(0.0, color="0.5", lw=0.6)
            ax.set_title(f"e {name}", fontsize=fs, pad=2)
        if self.vax is not None:
            self.vax.set_title("V (Lyapunov function)", fontsize=fs, pad=2)
            self.vax.set_yscale("log")
        for ax in [self.top, self.side, *self.err] + ([self.vax] if self.vax is not None else []):
            ax.tick_params(labelsize=fs - 1, pad=1)
            ax.grid(alpha=0.3)
        self.err[2].set_xlabel("time [s]", fontsize=fs, labelpad=1)
        self.err[5].set_xlabel("time [s]", fontsize=fs, labelpad=1)

    def set_tracks(self, tracks: list[Track]) -> None:
        """Replace the tracks (same count and layout as at construction) and rescale the axes."""
        from mpl_toolkits.mplot3d.art3d import Poly3DCollection

        if self.artists and len(tracks) != len(self.tracks):
            raise ValueError(f"tracks: expected {len(self.tracks)}, got {len(tracks)}")
        self.tracks = [
            Track(
                t.label,
                t.color,
                np.asarray(t.eta, float),
                None if t.thrust is None else np.asarray(t.thrust, float),
                None if t.V is None else np.asarray(t.V, float),
            )  # fmt: skip
            for t in tracks
        ]
        if not self.artists:
            n_thr = self.hull.positions.shape[0]
            for i, t in enumerate(self.tracks):
                ax = self.scenes[i if len(self.scenes) > 1 else 0]
                a: dict = {"scene": ax}
                a["box"] = Poly3DCollection(np.zeros((6, 4, 3)), facecolor=t.color, edgecolor="0.15",
                                            linewidths=0.5, alpha=0.35)  # fmt: skip
                ax.add_collection3d(a["box"])
                a["body_axes"] = [ax.plot([], [], [], color=c, lw=1.8)[0] for c in _AXIS_COLORS]
                a["thrusters"] = [
                    ax.plot([], [], [], "-", color=_THRUST_COLOR, lw=2.0, marker="o", markevery=[1], ms=2.5)[
                        0
                    ]
                    for _ in range(n_thr)
                ]
                a["trail3d"] = ax.plot([], [], [], "-", color=t.color, lw=1.2, label=t.label)[0]
                a["trail_top"] = self.top.plot([], [], "-", color=t.color, lw=1.0)[0]
                a["dot_top"] = self.top.plot([], [], "o", color=t.color, ms=3.5)[0]
                a["heading"] = self.top.plot([], [], "-", color=t.color, lw=1.8)[0]
                a["trail_side"] = self.side.plot([], [], "-", color=t.color, lw=1.0)[0]
                a["dot_side"] = self.side.plot([], [], "o", color=t.color, ms=3.5)[0]
                a["errors"] = [ax_e.plot([], [], "-", color=t.color, lw=1.0)[0] for ax_e in self.err]
                a["V"] = (
                    self.vax.plot([], [], "-", color=t.color, lw=1.0)[0] if self.vax is not None else None
                )
                self.artists.append(a)
            for ax in self.scenes if any(t.label for t in self.tracks) else []:
                ax.legend(loc="upper left", fontsize=self._fs, frameon=False, handlelength=1.2)
        self._limits()

    def _limits(self) -> None:
        pos = np.concatenate([t.eta[:, :3] for t in self.tracks])
        pos = np.vstack([pos[np.all(np.isfinite(pos), axis=1)], np.zeros((1, 3))])
        lo, hi = pos.min(axis=0), pos.max(axis=0)
        c = 0.5 * (lo + hi)
        r = 0.5 * float(np.max(hi - lo)) + 2.2 * self.hull.size  # room for the box and arrows
        for ax in self.scenes:
            ax.set_xlim(c[1] - r, c[1] + r)
            ax.set_ylim(c[0] - r, c[0] + r)
            ax.set_zlim(c[2] + r, c[2] - r)  # depth down
            ax.set_box_aspect((1, 1, 1))
        m = 0.6 * self.hull.size
        self._span = float(np.max(hi - lo)) + 2 * m
        self.top.set_xlim(lo[1] - m, hi[1] + m)
        self.top.set_ylim(lo[0] - m, hi[0] + m)
        self.side.set_xlim(lo[0] - m, hi[0] + m)
        self.side.set_ylim(hi[2] + m, lo[2] - m)  # depth increases downwards
        T = max(max(t.eta.shape[0] - 1 for t in self.tracks), 1) * self.dt
        with np.errstate(invalid="ignore"):
            err = np.concatenate([self._errors(t.eta) for t in self.tracks])
        for i, ax in enumerate(self.err):
            e = err[:, i][np.isfinite(err[:, i])]
            lim = max(float(np.max(np.abs(e))) if e.size else 0.0, 0.05 if i < 3 else 1.0) * 1.1
            ax.set_xlim(0, T)
            ax.set_ylim(-lim, lim)
        if self.vax is not None:
            self.vax.set_xlim(0, T)
            vs = np.concatenate([t.V for t in self.tracks if t.V is not None])
            vs = vs[np.isfinite(vs) & (vs > 0)]
            if vs.size:
                self.vax.set_ylim(vs.min() / 1.5, vs.max() * 1.5)

    @staticmethod
    def _errors(eta: np.ndarray) -> np.ndarray:
        """e = eta_d - eta with eta_d = 0, angles wrapped, in m and degrees, (T + 1, 6)."""
        e = -np.asarray(eta, dtype=float).copy()
        e[:, 3:] = np.degrees((e[:, 3:] + np.pi) % (2 * np.pi) - np.pi)
        return e

    # -- drawing --------------------------------------------------------------------------------

    def draw(self, k: int) -> None:
        """Set every artist to step k: the pose eta[k], the force command of step k (of the last
        step at k = T) and the histories up to k; a diverged track (NaN) keeps its last pose."""
        k_max = max(t.eta.shape[0] - 1 for t in self.tracks)
        k = int(min(max(k, 0), k_max))
        for t, a in zip(self.tracks, self.artists):
            kk = min(k, t.eta.shape[0] - 1)
            ok = np.flatnonzero(np.all(np.isfinite(t.eta[: kk + 1]), axis=1))
            j = int(ok[-1]) if ok.size else 0
            eta = np.nan_to_num(t.eta[j])
            a["box"].set_verts(np.stack(_enu(self.hull.faces(eta)), axis=-1))
            for line, seg in zip(a["body_axes"], self.hull.body_axes(eta)):
                line.set_data_3d(*_enu(seg))
            f = None
            if t.thrust is not None and t.thrust.shape[0]:
                f = t.thrust[min(j, t.thrust.shape[0] - 1)]
            segs, sat = self.hull.thrusts(eta, f)
            for line, seg, s in zip(a["thrusters"], segs, sat):
                line.set_data_3d(*_enu(seg))
                line.set_color(SATURATED_COLOR if s else _THRUST_COLOR)
            tr = t.eta[: kk + 1]
            a["trail3d"].set_data_3d(*_enu(tr[:, :3]))
            a["trail_top"].set_data(tr[:, 1], tr[:, 0])
            a["dot_top"].set_data([eta[1]], [eta[0]])
            hl = 0.12 * self._span  # the heading, a fixed fraction of the view
            a["heading"].set_data(
                [eta[1], eta[1] + hl * np.sin(eta[5])], [eta[0], eta[0] + hl * np.cos(eta[5])]
            )
            a["trail_side"].set_data(tr[:, 0], tr[:, 2])
            a["dot_side"].set_data([eta[0]], [eta[2]])
            time = np.arange(kk + 1) * self.dt
            e = self._errors(tr)
            for i, line in enumerate(a["errors"]):
                line.set_data(time, e[:, i])
            if a["V"] is not None and t.V is not None:
                n = min(kk + 1, t.V.shape[0])
                a["V"].set_data(time[:n], t.V[:n])
        self.title.set_text(f"{self.prefix}t = {k * self.dt:6.2f} s   step {k}/{k_max}".lstrip())
        self.k = k

    def rgb(self) -> np.ndarray:
        """The current frame, (height, width, 3) uint8."""
        self.canvas.draw()
        return np.asarray(self.canvas.buffer_rgba())[..., :3].copy()
