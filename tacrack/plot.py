"""Plots of a run's metrics over drying time (matplotlib, Agg, no pyplot).

    python -m tacrack.demo plot OUT [--width 1280] [--height 720] [--path P]

``plot_run(OUT)`` reads ``OUT/metrics.csv`` (and the scene from ``OUT/lattice.npz``)
and writes ``OUT/plot.png``: stacked panels sharing the drying-time axis (broken
springs; cracked surface, the surface springs exposed by cracks; fragments; the
deepest crack where metrics.csv has it; the tip sag where the body overhangs a table
edge), with the paper's stage times as dashed vertical lines.

``InsetPlot`` is the small version for the animation: matplotlib draws it once, and
``frame(hour)`` puts a marker on it in numpy (tens of microseconds), for
``composite`` to blend onto a rendered frame.

Matplotlib is imported on first use only, so importing this module costs nothing.
"""
from __future__ import annotations

import argparse
import csv
import io
import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tacrack.cli import OneLineParser
from tacrack.recorder import atomic_write, run_file

PLOT_NAME = "plot.png"
MIN_SIDE, MAX_SIDE = 64, 8192
"""accepted plot width / height [px]"""
CURVE_COLOR = "#b03a2e"
"""every data curve (brick red); the tests look for it in the image"""
STAGE_COLOR = "#6e6e6e"
MARKER_COLOR = (31, 78, 121)
"""the inset's moving dot and line (dark blue), RGB"""
REQUIRED = ("time_h", "broken_springs", "surface_springs", "fragments")


class PlotInputError(ValueError):
    """A run folder that cannot be plotted (one-line message)."""


@dataclass(frozen=True)
class StageMark:
    hour: float
    label: str
    """the main plot's label"""
    short: str
    """the inset's label"""


_STAGES = {
    # the paper's photographs of the drying cube
    "cube": (StageMark(13.0, "13 h", "13 h"), StageMark(17.0, "17 h", "17 h"),
             StageMark(25.0, "25 h", "25 h")),
    # the paper's simulation of the plate on a table edge
    "plate": (StageMark(10.0, "bent", "bent"), StageMark(20.0, "cracks across", "cracks"),
              StageMark(55.0, "broken at the table edge", "broken")),
}

PANELS = {
    "broken_springs": "broken springs",
    "cracked_surface": "cracked surface\n[springs]",
    "fragments": "fragments",
    "deepest_crack_cm": "deepest crack\n[cm]",
    "tip_sag_cm": "tip sag [cm]",
}
"""panel key -> y-axis label, in the order they are stacked"""


# --- input ------------------------------------------------------------------------------
def _float(text) -> float:
    if text is None:
        return math.nan
    text = text.strip()
    if text in ("True", "False"):
        return float(text == "True")
    try:
        return float(text)
    except ValueError:
        return math.nan


def read_rows(out_dir) -> list[dict]:
    """The rows of OUT/metrics.csv as dicts of floats (``snapshot`` stays a string), in
    file order. Raises PlotInputError (one line) when the folder or the file is missing,
    unreadable or empty, a required column is missing, or a row has no time."""
    out = Path(out_dir)
    path = run_file(out, "metrics.csv", PlotInputError,
                    f"{out} has no metrics.csv (not a tacrack output folder?)")
    try:
        with open(path, newline="", encoding="utf-8") as f:
            reader = csv.DictReader(f)
            header = reader.fieldnames or []
            missing = [c for c in REQUIRED if c not in header]
            if not header:
                raise PlotInputError(f"{path} is empty")
            if missing:
                raise PlotInputError(f"{path} has no column {missing[0]!r} "
                                     f"(header: {','.join(str(h) for h in header)[:120]})")
            rows = []
            for row in reader:
                line = reader.line_num
                if None in row or any(v is None for v in row.values()):
                    n = len(header) + len(row.get(None) or []) - sum(
                        v is None for k, v in row.items() if k is not None)
                    raise PlotInputError(f"{path}, line {line}: {n} field(s), the header has "
                                         f"{len(header)} (a damaged row)")
                rec = {k: (v.strip() if k == "snapshot" else _float(v)) for k, v in row.items()}
                if not math.isfinite(rec["time_h"]):
                    raise PlotInputError(f"{path}, line {line}: time_h is not a number "
                                         f"({row['time_h']!r})")
                rows.append(rec)
    except PlotInputError:
        raise
    except UnicodeDecodeError as exc:
        raise PlotInputError(f"{path} is not text ({exc.reason} at byte {exc.start})") from None
    except (OSError, csv.Error) as exc:
        raise PlotInputError(f"cannot read {path} ({getattr(exc, 'strerror', None) or exc})") from None
    if not rows:
        raise PlotInputError(f"{path} has no rows (the run wrote no frame)")
    return rows


def read_scene(out_dir) -> dict:
    """The scene dict saved in OUT/lattice.npz, or {} when there is none to read."""
    from tacrack.surface import parse_scene
    try:
        with np.load(Path(out_dir) / "lattice.npz", allow_pickle=False) as z:
            return parse_scene(z["scene"]) if "scene" in z.files else {}
    except Exception:  # absent or damaged: the plot only loses its title and stage marks
        return {}


def _finite_table_edge(scene: dict) -> bool:
    support = scene.get("support") if isinstance(scene, dict) else None
    if not isinstance(support, dict):
        return False
    try:
        return math.isfinite(float(support.get("table_x_max")))
    except (TypeError, ValueError):
        return False


def has_sag(scene: dict) -> bool:
    """Whether the tip sag means something: the plate scene, or a body on a finite table."""
    return (scene or {}).get("name") == "plate" or _finite_table_edge(scene or {})


def _column(rows, key) -> np.ndarray:
    return np.array([r.get(key, math.nan) for r in rows], dtype=float)


def panels_for(rows, scene) -> list[str]:
    """The panels plot_run draws, top to bottom (keys of PANELS)."""
    keys = ["broken_springs", "cracked_surface", "fragments"]
    if any("deepest_crack_cm" in r for r in rows) and np.isfinite(_column(rows, "deepest_crack_cm")).any():
        keys.append("deepest_crack_cm")
    if has_sag(scene) and np.isfinite(_column(rows, "tip_sag_cm")).any():
        keys.append("tip_sag_cm")
    return keys


def panel_values(rows, key) -> np.ndarray:
    """The y values of panel ``key``, one per row (nan where there is none)."""
    if key == "cracked_surface":
        s = _column(rows, "surface_springs")
        first = s[np.isfinite(s)]
        return s - first[0] if first.size else s
    return _column(rows, key)


def stage_marks(scene) -> list[StageMark]:
    """The paper's stage times for this scene (cube: its photographs at 13, 17, 25 h;
    plate: its simulation bent at 10 h, cracked across at 20 h, broken at 55 h)."""
    return list(_STAGES.get((scene or {}).get("name"), ()))


def visible_stage_marks(rows, scene) -> list[StageMark]:
    """The stage marks inside the run's time span (the ones drawn)."""
    t = _column(rows, "time_h")
    lo, hi = float(t.min()), float(t.max())
    return [m for m in stage_marks(scene) if lo - 1e-9 <= m.hour <= hi + 1e-9]


def _xlim(t: np.ndarray) -> tuple[float, float]:
    lo, hi = float(t.min()), float(t.max())
    if hi - lo < 1e-9:
        return lo - 1.0, hi + 1.0
    pad = 0.015 * (hi - lo)
    return lo - pad, hi + pad


def _ellipsize(text: str, n: int) -> str:
    return text if len(text) <= n else text[: n // 3] + "..." + text[-(2 * n // 3 - 3):]


def _check_size(width, height):
    for name, v in (("width", width), ("height", height)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not MIN_SIDE <= v <= MAX_SIDE:
            raise PlotInputError(f"plot {name} must be a whole number of pixels in "
                                 f"[{MIN_SIDE}, {MAX_SIDE}], got {v!r}")


# --- matplotlib -------------------------------------------------------------------------
def _new_figure(width: int, height: int, dpi: float, **kw):
    try:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ImportError as exc:
        raise PlotInputError(f"matplotlib is needed for plots ({exc}); "
                             "pip install 'matplotlib>=3.6'") from None
    # a hair over the size: Agg truncates the figure's pixel size
    fig = Figure(figsize=((width + 1e-3) / dpi, (height + 1e-3) / dpi), dpi=dpi, **kw)
    FigureCanvasAgg(fig)
    return fig


def _rgba(fig, width: int, height: int) -> np.ndarray:
    """Draw ``fig``; its pixels as (height, width, 4) uint8, exactly that size."""
    fig.canvas.draw()
    img = np.asarray(fig.canvas.buffer_rgba())
    if img.shape[:2] != (height, width):  # never seen; guards the size promise
        out = np.full((height, width, 4), 255, np.uint8)
        h, w = min(height, img.shape[0]), min(width, img.shape[1])
        out[:h, :w] = img[:h, :w]
        img = out
    return np.array(img, dtype=np.uint8, copy=True)


def figure_for(rows, scene, *, title: str = "", width: int = 1280, height: int = 720):
    """The plot as a matplotlib Figure (Agg canvas attached, not drawn). Each panel's
    axes has the panel key as its gid; stage lines are Line2D with gid 'stage'."""
    from matplotlib.ticker import MaxNLocator
    _check_size(width, height)
    # fonts and lines grow slower than the image: sqrt of the size ratio
    scale = float(np.clip(math.sqrt(min(width / 1280, height / 720)), 0.55, 2.5))
    fig = _new_figure(width, height, 100.0 * scale, layout="constrained", facecolor="white")
    keys = panels_for(rows, scene)
    t = _column(rows, "time_h")
    order = np.argsort(t, kind="stable")
    t = t[order]
    axes = fig.subplots(len(keys), 1, sharex=True, squeeze=False)[:, 0]
    marks = visible_stage_marks(rows, scene)
    style = dict(marker="o", markersize=3.0 if len(t) <= 80 else 0, linewidth=2.0)
    for ax, key in zip(axes, keys):
        ax.set_gid(key)
        y = panel_values(rows, key)[order]
        if key == "fragments":
            ax.step(t, y, where="post", color=CURVE_COLOR, **style)
            ax.yaxis.set_major_locator(MaxNLocator(integer=True, nbins=4))
        else:
            ax.plot(t, y, color=CURVE_COLOR, **style)
            ax.yaxis.set_major_locator(MaxNLocator(nbins=4, integer=key != "deepest_crack_cm"
                                                   and key != "tip_sag_cm"))
        ax.set_ylabel(PANELS[key], fontsize=9)
        ax.tick_params(labelsize=8)
        ax.grid(True, color="#e4e4e4", linewidth=0.6)
        ax.set_axisbelow(True)
        fy = y[np.isfinite(y)]
        if fy.size and fy.max() - fy.min() < 1e-12:  # a flat curve: off the axes' frame
            c, d = float(fy[0]), (1.0 if key in ("broken_springs", "cracked_surface",
                                                 "fragments") else 0.1)
            ax.set_ylim(c - d, c + d)
        for m in marks:
            ax.axvline(m.hour, color=STAGE_COLOR, linestyle=(0, (4, 3)), linewidth=1.0,
                       gid="stage", zorder=1.5)
    axes[0].set_xlim(*_xlim(t))
    span = axes[0].get_xlim()
    for m in marks:  # labels above the top panel
        right = (m.hour - span[0]) > 0.7 * (span[1] - span[0])
        axes[0].annotate(f"{m.label}" if m.label.endswith(" h") else f"{m.label} ({m.hour:g} h)",
                         xy=(m.hour, 1.0), xycoords=("data", "axes fraction"),
                         xytext=(-3 if right else 3, 2), textcoords="offset points",
                         ha="right" if right else "left", va="bottom", fontsize=8,
                         color="#444444", gid="stage-label")
    axes[-1].set_xlabel("drying time [h]", fontsize=9)
    if title:
        fig.suptitle(title, fontsize=11)
    return fig


def plot_run(out_dir, path=None, *, width: int = 1280, height: int = 720) -> Path:
    """Write the run's metrics plot, ``width`` x ``height`` pixels, to ``path`` (default
    OUT/plot.png), atomically; returns its path. PlotInputError for an unusable folder."""
    out = Path(out_dir)
    _check_size(width, height)
    rows = read_rows(out)
    scene = read_scene(out)
    name = scene.get("name") or "run"
    fig = figure_for(rows, scene, title=f"{name}: {_ellipsize(str(out), 90)}",
                     width=width, height=height)
    img = _rgba(fig, width, height)
    target = Path(path) if path is not None else out / PLOT_NAME
    from PIL import Image
    buf = io.BytesIO()
    Image.fromarray(img[:, :, :3]).save(buf, format="PNG", optimize=False)
    atomic_write(target, lambda fh: fh.write(buf.getvalue()))
    return target


# --- the animation's inset -----------------------------------------------------------
class InsetPlot:
    """A small plot of broken springs against drying time, drawn once by matplotlib;
    ``frame(hour)`` returns it with a marker at ``hour`` (numpy only).

    ``InsetPlot(rows, scene, size=(320, 180))``, or ``InsetPlot.from_run(OUT)``.
    Attributes: ``width``, ``height``, ``base`` (the static (h, w, 4) uint8 RGBA image,
    read-only), ``plot_box`` (the axes' pixel box: left, top, right, bottom, pixel
    edges, y down). ``x_pixel(hour)``, ``y_pixel(value)`` map data to pixel centres
    (floats, x right, y down); ``value_at(hour)`` is the curve's value (linear between
    frames, held at the ends)."""

    def __init__(self, rows, scene=None, size=(320, 180), *, background_alpha: float = 0.82):
        width, height = (int(v) for v in size)
        _check_size(width, height)
        if not rows:
            raise PlotInputError("no metrics rows to plot")
        scene = scene or {}
        self.width, self.height = width, height
        t = _column(rows, "time_h")
        y = _column(rows, "broken_springs")
        keep = np.isfinite(t) & np.isfinite(y)
        if not keep.any():
            raise PlotInputError("no row has a time and a broken-spring count")
        order = np.argsort(t[keep], kind="stable")
        self._t, self._y = t[keep][order], y[keep][order]
        from matplotlib.ticker import MaxNLocator
        s = min(width / 320, height / 180)
        font = float(np.clip(6.5 * s, 5.0, 14.0))
        fig = _new_figure(width, height, 100.0, facecolor=(1, 1, 1, background_alpha))
        ax = fig.add_axes((0.15, 0.2, 0.81, 0.66))
        ax.set_facecolor("none")
        ax.plot(self._t, self._y, color=CURVE_COLOR, linewidth=1.6 * s)
        ax.set_xlim(*_xlim(self._t))
        lo, hi = float(self._y.min()), float(self._y.max())
        ax.set_ylim(lo - 0.06 * max(hi - lo, 1.0), hi + 0.06 * max(hi - lo, 1.0))
        ax.yaxis.set_major_locator(MaxNLocator(nbins=3, integer=True))
        ax.xaxis.set_major_locator(MaxNLocator(nbins=5))
        ax.tick_params(labelsize=font, length=2.5 * s, pad=1.5 * s, width=0.6 * s)
        for side in ax.spines.values():
            side.set_linewidth(0.6 * s)
        ax.set_xlabel("drying time [h]", fontsize=font, labelpad=1)
        ax.set_title("broken springs", fontsize=font, loc="left", pad=2)
        span = ax.get_xlim()
        for m in visible_stage_marks(rows, scene):
            ax.axvline(m.hour, color=STAGE_COLOR, linestyle=(0, (3, 2)), linewidth=0.8 * s)
            right = (m.hour - span[0]) > 0.75 * (span[1] - span[0])
            ax.annotate(m.short, xy=(m.hour, 1.0), xycoords=("data", "axes fraction"),
                        xytext=(-2 if right else 2, -2), textcoords="offset points",
                        ha="right" if right else "left", va="top", fontsize=font * 0.85,
                        color="#444444")
        self.base = _rgba(fig, width, height)
        self.base.setflags(write=False)
        # data -> display (origin bottom-left, pixel edges) -> pixel centres, y down
        (x0, y0), (x1, y1) = ax.transData.transform([(span[0], ax.get_ylim()[0]),
                                                     (span[1], ax.get_ylim()[1])])
        self._ax = (span, ax.get_ylim(), (x0, x1), (y0, y1))
        bb = ax.get_window_extent()
        self.plot_box = (float(bb.x0), float(height - bb.y1), float(bb.x1), float(height - bb.y0))
        self._radius = max(2.0, 3.2 * s)
        self._marker = np.array(MARKER_COLOR, np.float32)

    @classmethod
    def from_run(cls, out_dir, size=(320, 180), **kw) -> "InsetPlot":
        return cls(read_rows(out_dir), read_scene(out_dir), size, **kw)

    def x_pixel(self, hour: float) -> float:
        (h0, h1), _, (x0, x1), _ = self._ax
        return x0 + (float(hour) - h0) * (x1 - x0) / (h1 - h0) - 0.5

    def y_pixel(self, value: float) -> float:
        _, (v0, v1), _, (y0, y1) = self._ax
        return self.height - (y0 + (float(value) - v0) * (y1 - y0) / (v1 - v0)) - 0.5

    def value_at(self, hour: float) -> float:
        return float(np.interp(float(hour), self._t, self._y))

    def frame(self, hour: float) -> np.ndarray:
        """The inset with the marker at ``hour`` (clamped to the run's span): a 1 px
        vertical line through the plot box and a dot on the curve. (h, w, 4) uint8 RGBA."""
        img = self.base.copy()
        hour = min(max(float(hour), float(self._t[0])), float(self._t[-1]))
        left, top, right, bottom = self.plot_box
        cx = self.x_pixel(hour)
        col = int(round(cx))
        if 0 <= col < self.width:
            r0, r1 = max(int(math.ceil(top)), 0), min(int(bottom), self.height)
            _over(img[r0:r1, col:col + 1], self._marker, 0.75)
        cy = self.y_pixel(self.value_at(hour))
        r = self._radius
        xa, xb = max(int(cx - r - 1), 0), min(int(cx + r + 2), self.width)
        ya, yb = max(int(cy - r - 1), 0), min(int(cy + r + 2), self.height)
        if xa < xb and ya < yb:
            yy, xx = np.mgrid[ya:yb, xa:xb]
            cover = np.clip(r + 0.5 - np.hypot(xx - cx, yy - cy), 0.0, 1.0).astype(np.float32)
            _over(img[ya:yb, xa:xb], self._marker, cover)
        return img

    def marker_column(self, hour: float) -> int:
        """The pixel column of the marker's vertical line at ``hour``."""
        hour = min(max(float(hour), float(self._t[0])), float(self._t[-1]))
        return int(round(self.x_pixel(hour)))

    def composite(self, rgb_frame: np.ndarray, hour: float, corner: str = "top-right",
                  margin: int = 12) -> np.ndarray:
        """``composite(rgb_frame, self.frame(hour), corner, margin)``."""
        return composite(rgb_frame, self.frame(hour), corner=corner, margin=margin)


def _over(dst: np.ndarray, rgb: np.ndarray, alpha) -> None:
    """Paint ``rgb`` with coverage ``alpha`` (scalar or (h, w)) over straight-alpha RGBA
    ``dst`` in place."""
    a = np.asarray(alpha, np.float32)
    if a.ndim == 2:
        a = a[:, :, None]
    da = dst[..., 3:4].astype(np.float32) / 255.0
    out_a = a + da * (1.0 - a)
    safe = np.where(out_a > 0, out_a, 1.0)
    col = (rgb * a + dst[..., :3].astype(np.float32) * da * (1.0 - a)) / safe
    dst[..., :3] = np.clip(col + 0.5, 0, 255).astype(np.uint8)
    dst[..., 3:4] = np.clip(out_a * 255.0 + 0.5, 0, 255).astype(np.uint8)


CORNERS = ("top-right", "top-left", "bottom-right", "bottom-left")


def composite(rgb_frame: np.ndarray, inset_rgba: np.ndarray, corner: str = "top-right",
              margin: int = 12) -> np.ndarray:
    """A copy of ``rgb_frame`` ((H, W, 3) uint8) with the RGBA ``inset_rgba`` alpha-blended
    in ``corner`` (top-right, top-left, bottom-right, bottom-left), ``margin`` pixels
    from its edges; an inset larger than the frame is clipped."""
    frame = np.asarray(rgb_frame)
    inset = np.asarray(inset_rgba)
    if frame.ndim != 3 or frame.shape[2] != 3:
        raise ValueError(f"rgb_frame must be (H, W, 3), got {frame.shape}")
    if inset.ndim != 3 or inset.shape[2] != 4:
        raise ValueError(f"inset must be (h, w, 4) RGBA, got {inset.shape}")
    if corner not in CORNERS:
        raise ValueError(f"corner must be one of {', '.join(CORNERS)}, got {corner!r}")
    out = np.array(frame, dtype=np.uint8, copy=True)
    H, W = out.shape[:2]
    h, w = inset.shape[:2]
    m = max(int(margin), 0)
    top = m if corner.startswith("top") else H - m - h
    left = m if corner.endswith("left") else W - m - w
    y0, x0 = max(top, 0), max(left, 0)
    y1, x1 = min(top + h, H), min(left + w, W)
    if y0 >= y1 or x0 >= x1:
        return out
    src = inset[y0 - top:y1 - top, x0 - left:x1 - left].astype(np.float32)
    a = src[..., 3:4] / 255.0
    region = out[y0:y1, x0:x1].astype(np.float32)
    out[y0:y1, x0:x1] = np.clip(src[..., :3] * a + region * (1.0 - a) + 0.5, 0, 255).astype(np.uint8)
    return out


# --- command line ------------------------------------------------------------------------


def _side(text):
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a whole number: {text!r}") from None
    if not MIN_SIDE <= v <= MAX_SIDE:
        raise argparse.ArgumentTypeError(f"must be in [{MIN_SIDE}, {MAX_SIDE}], got {text}")
    return v


def build_parser(prog: str = "python -m tacrack.plot") -> argparse.ArgumentParser:
    p = OneLineParser(prog=prog, description=(
        "Plot a run's metrics over drying time: broken springs, cracked surface, fragments, "
        "the deepest crack (when recorded) and the tip sag (plate, or a body on a table "
        "edge), with the paper's stage times as dashed lines. Writes OUT/plot.png."))
    p.add_argument("folder", help="a tacrack output folder (metrics.csv, lattice.npz)")
    p.add_argument("--width", type=_side, default=1280, help="pixels (default: 1280)")
    p.add_argument("--height", type=_side, default=720, help="pixels (default: 720)")
    p.add_argument("--path", default=None, help="where to write (default: FOLDER/plot.png)")
    return p


def main(argv=None, prog: str = "python -m tacrack.plot") -> int:
    """``plot FOLDER [--width W] [--height H] [--path P]``: writes the plot, prints its
    path, returns 0; bad input or a failed write: one line on stderr, returns 2."""
    parser = build_parser(prog)
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help (0) or a usage error (2, already printed)
        return int(exc.code or 0)
    prog = parser.prog
    try:
        path = plot_run(args.folder, args.path, width=args.width, height=args.height)
    except PlotInputError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        where = f": {exc.filename}" if getattr(exc, "filename", None) else ""
        print(f"{prog}: error: cannot write the plot ({exc.strerror or exc}{where})", file=sys.stderr)
        return 2
    print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
