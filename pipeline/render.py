"""What the report's sections share: read-only access to the processed tables, and the HTML of
a table or a numbered figure (docs/methods.md §11).

Every section is ``section(report)`` → HTML or ``None``, where ``report`` is a :class:`Report`:
the study's tables (``report.get(name)``), one colour per subject, and the two builders
:meth:`Report.table` (a scrolling box with readable headers, each column's definition as a
tooltip, numbers rounded to their precision, a link to the table's CSV) and
:meth:`Report.figure` (a numbered ``<figure>`` with its caption; the PNG embedded so that the
report is one file, and the same figure kept as SVG and PDF for a manuscript). Metadata that
would change between runs is stripped, so the same tables give the same bytes. This module
imports no section: every stage's report section imports it (docs/architecture.md).
"""

from __future__ import annotations

import base64
import dataclasses
import html
import io
import json
import math
import os
import re
import unicodedata
import urllib.parse
from collections.abc import Callable
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from .tables import read_table

if TYPE_CHECKING:
    from types import ModuleType

    from matplotlib.figure import Figure

__all__ = ["HOLLOW", "UNITS", "FigureFile", "Report", "Tables", "column_label", "display_points",
           "equal_runs", "format_p", "format_values", "number_figures", "pyplot", "slug",
           "source_date", "split_unit"]

#: Image resolution inside the vector files (none is rasterised today) [dots per inch].
VECTOR_IMAGE_DPI = 100
_configured = False


def pyplot() -> ModuleType:
    """``matplotlib.pyplot`` with the report's settings, imported on first use: matplotlib is a
    fifth of a second or more to import, and most commands draw nothing. Every function that
    draws calls this first."""
    global _configured
    import matplotlib
    if not _configured:
        matplotlib.use("Agg")
        # The same SVG ids and no dates inside the vector files: same tables, same bytes. SVG
        # text stays text (editable in a manuscript, and a third less time than glyph paths).
        matplotlib.rcParams["svg.hashsalt"] = "nmes"
        matplotlib.rcParams["svg.fonttype"] = "none"
        matplotlib.rcParams["savefig.dpi"] = VECTOR_IMAGE_DPI
        # Titles at a fixed height above their axes: placing them around tick labels is redone
        # at every draw (the same place for every figure here, which has no ticks above an axes).
        matplotlib.rcParams["axes.titley"] = 1.0
        _configured = True
    import matplotlib.pyplot as plt
    return plt


#: Unit suffixes of nmes's column names (docs/output-layout.md) and how a header shows them;
#: the longest suffix that matches wins.
UNITS = {
    "nm_per_s": "N·m/s", "per_s": "1/s", "nm": "N·m", "ms": "ms", "s": "s",
    "deg": "°", "dps": "°/s", "w": "W", "n": "N", "hz": "Hz", "pct": "%", "percent": "%",
    "m": "m", "mm": "mm", "ma": "mA", "v": "V", "kg": "kg", "rpm": "rpm", "ppm": "ppm",
}
_SUFFIXES = sorted(UNITS, key=len, reverse=True)
#: Names whose suffix is ambiguous ("_min" is minutes here, a minimum in ``pearson_r_min``).
LABELS = {"time_min": "time [min]", "time_from_first_min": "time from first [min]"}

#: Subject colours: one per subject, in the study's subject order, throughout the report.
SUBJECT_PALETTE = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2",
                   "#7f7f7f", "#bcbd22", "#17becf")


def source_date() -> datetime | None:
    """``SOURCE_DATE_EPOCH`` (the reproducible-builds convention) as a UTC time, or ``None``."""
    epoch = os.environ.get("SOURCE_DATE_EPOCH", "").strip()
    if not epoch.isdigit():
        return None
    return datetime.fromtimestamp(int(epoch), tz=timezone.utc)


def slug(text: str) -> str:
    """An HTML id from a heading's text: lower case, ASCII letters and digits joined by '-'."""
    plain = unicodedata.normalize("NFKD", html.unescape(re.sub(r"<[^>]+>", "", text)))
    letters = "".join(c for c in plain if not unicodedata.combining(c)).lower()
    return re.sub(r"[^a-z0-9]+", "-", letters).strip("-") or "section"


def split_unit(name: str) -> tuple[str, str]:
    """A column name's stem and unit suffix: ``rise_delay_ms`` → ("rise_delay", "ms"); the
    longest suffix of :data:`UNITS` wins; ("name", "") without one."""
    for suffix in _SUFFIXES:
        if name.endswith("_" + suffix) and len(name) > len(suffix) + 1:
            return name[:-len(suffix) - 1], suffix
    return name, ""


def column_label(name: str) -> str:
    """A readable header from a column name: ``net_torque_nm`` → "net torque [N·m]"."""
    if name in LABELS:
        return LABELS[name]
    stem, suffix = split_unit(name)
    return f"{stem.replace('_', ' ')} [{UNITS[suffix]}]" if suffix else name.replace("_", " ")


def format_p(p: float) -> str:
    """A p value in APA style: three decimals without the leading zero, "< .001" below that."""
    if not np.isfinite(p):
        return ""
    if p < 0.001:
        return "< .001"
    return f"{p:.3f}".lstrip("0") if p < 1 else "1.000"


def _decimals(name: str) -> int | None:
    """Decimals a column is shown with (docs/methods.md §11.2), or None: three significant
    figures."""
    if name in ("p", "mauchly_p") or name.startswith("p_") or name.endswith("_p"):
        return -1                                   # APA p
    if name in ("r", "pearson_r") or name.startswith(("pearson_r", "r_")) or name == "corr":
        return 2
    if name.startswith("calibration_r2"):
        return 5                                    # the lab's floors are 0.999 and above
    if name in ("r2", "eps_gg", "np2", "ng2", "mauchly_w") or name.startswith("r2"):
        return 3
    if name in ("F", "t", "cohen_d") or name.startswith("t_"):
        return 2
    if name.startswith(("sync_", "c1_", "drift_")) and name.endswith("_ms"):
        return 2                    # sub-sample: interpolated crossings, offsets about a line
    for suffix, places in (("_nm_per_s", 1), ("_per_s", 3), ("_ms", 0), ("_deg", 1), ("_dps", 1), ("_pct", 1), ("_percent", 1),
                           ("_s", 3), ("_hz", 1), ("_mm", 1), ("_m", 4), ("_ma", 1),
                           ("_nm", 2), ("_w", 1), ("_n", 1), ("_v", 3)):
        if name.endswith(suffix):
            return places
    return None


def _significant(v: float, digits: int = 3) -> str:
    if v == 0:
        return "0"
    magnitude = math.floor(math.log10(abs(v)))
    if magnitude < -5:                              # rounding noise, not a readable decimal
        return f"{v:.{digits - 1}e}"
    if magnitude >= digits - 1:
        return f"{v:.0f}"
    return f"{v:.{digits - 1 - magnitude}f}"


def format_values(values: pd.Series, name: str) -> list[str]:
    """Each value of one column as text: blank when missing, numbers to their precision."""
    if pd.api.types.is_bool_dtype(values.dtype):
        return ["" if pd.isna(v) else ("yes" if v else "no") for v in values]
    if pd.api.types.is_integer_dtype(values.dtype):
        return ["" if pd.isna(v) else str(int(v)) for v in values]
    if pd.api.types.is_float_dtype(values.dtype):
        places = _decimals(name)
        out = []
        for v in values.to_numpy(dtype=float, na_value=np.nan):
            if not np.isfinite(v):
                out.append("" if np.isnan(v) else ("∞" if v > 0 else "−∞"))
            elif places == -1:
                out.append(format_p(v))
            elif name.startswith(("df", "n_")) and float(v).is_integer():
                out.append(str(int(v)))
            elif places is None:
                out.append(_significant(v))
            else:
                out.append(f"{v:.{places}f}")
        return [s.replace("-", "−", 1) if s.startswith("-") else s for s in out]
    return ["" if v is None or (not isinstance(v, str) and pd.isna(v)) else str(v)
            for v in values]


def _code_spans(text: str) -> str:
    """HTML-escaped text with `backticked` spans as <code>."""
    return re.sub(r"`([^`]+)`", r"<code>\1</code>", html.escape(text))


def display_points(x: np.ndarray, y: np.ndarray, n: int = 1600) -> tuple[np.ndarray, np.ndarray]:
    """At most about ``n`` points of a line for display: in each of ``n // 2`` equal runs of
    samples its minimum and maximum, in time order, so that spikes and the envelope stay
    visible (a screen shows no more; docs/methods.md §11.3)."""
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    if len(x) <= n:
        return x, y
    runs = n // 2
    edges = np.linspace(0, len(x), runs + 1).astype(int)
    width = int(np.diff(edges).max())
    index = np.minimum(edges[:-1, None] + np.arange(width)[None, :], edges[1:, None] - 1)
    block = y[index]
    filled = np.where(np.isnan(block), np.inf, block)
    lo = index[np.arange(runs), np.argmin(filled, axis=1)]
    hi = index[np.arange(runs), np.argmax(np.where(np.isnan(block), -np.inf, block), axis=1)]
    keep = np.sort(np.stack([lo, hi], axis=1), axis=1).ravel()
    return x[keep], y[keep]


#: The face of a hollow marker: transparent, so that markers of one colour are one colour for
#: matplotlib, which then draws all of them in one call ("none" makes it draw them one by one,
#: in Python, in each file: most of a scatter's time).
HOLLOW = (0.0, 0.0, 0.0, 0.0)


def equal_runs(values) -> list[slice]:
    """The runs of equal consecutive values, in order: ``["a", "a", "b", "a"]`` → ``[0:2, 2:3,
    3:4]``. One artist per run of a colour draws in the same order as one artist of many colours,
    and an artist of one colour is drawn in one call."""
    values = list(values)
    starts = [i for i in range(len(values)) if i == 0 or values[i] != values[i - 1]]
    return [slice(a, b) for a, b in zip(starts, starts[1:] + [len(values)])]


class Tables:
    """Read-only access to one study's processed tables, each read once."""

    def __init__(self, directory: Path):
        self.directory = Path(directory)
        self._cache: dict[str, pd.DataFrame | None] = {}
        self.read: dict[str, None] = {}     # files read, in order: a report section's inputs

    def get(self, name: str) -> pd.DataFrame | None:
        self.read[f"{name}.parquet"] = None
        if name not in self._cache:
            self._cache[name] = read_table(self.directory, name)
        return self._cache[name]

    def settings(self) -> dict:
        return self.document("settings.json")

    def document(self, name: str) -> dict:
        """A JSON file of the processed folder (``settings.json``, ``provenance.json``), or {}."""
        self.read[name] = None
        path = self.directory / name
        return json.loads(path.read_text()) if path.is_file() else {}


@dataclass(frozen=True)
class FigureFile:
    """One numbered figure of the report and its vector files' bytes."""

    number: int
    name: str
    caption: str
    svg: bytes
    pdf: bytes

    @property
    def stem(self) -> str:
        return f"{self.number:02d}-{self.name}"


#: A section's figures are numbered 1, 2, … within it and written as these tokens; the page
#: renumbers them in document order (:func:`number_figures`), so sections can be built apart.
_NUMBER, _STEM = "\x00fig{}\x00", "\x00stem{}\x00"
_TOKEN = re.compile("\x00(fig|stem)(\\d+)\x00")


def number_figures(body: str, figures: list[FigureFile], offset: int
                   ) -> tuple[str, list[FigureFile]]:
    """A section's HTML and figures with its local figure numbers ``k`` made ``offset + k``."""
    def number(match: re.Match) -> str:
        n = offset + int(match.group(2))
        return str(n) if match.group(1) == "fig" else f"{n:02d}"
    return (_TOKEN.sub(number, body),
            [dataclasses.replace(f, number=offset + f.number) for f in figures])


class _ThreeRenderers:
    """One draw of a figure into the SVG, the PDF and the Agg (PNG) renderer.

    The figure is drawn in points (72 per inch, the vector files' unit); every drawing call goes
    to the SVG and PDF renderers as it is and to the Agg renderer scaled to its pixels, and every
    question (text extents, canvas size) is answered by the PDF renderer. Much of a draw is the
    artists' own work (ticks, text layout, legends), not the renderers': one draw instead of
    three is a third less time. The PDF is the bytes ``savefig`` writes; in the SVG and PNG,
    text sits where the PDF's font metrics put it (SVG anchors move by thousandths of a point,
    PNG text by a pixel or two). A call without a translation for Agg (an image, TeX, an Agg
    filter) sets :attr:`agg_ok` false, and the PNG is then drawn again on its own.
    """

    def __init__(self, svg, pdf, agg, pixels_per_point: float):
        from matplotlib.transforms import Affine2D
        self._svg, self._pdf, self._agg = svg, pdf, agg
        self._k = pixels_per_point
        self._scale = Affine2D().scale(pixels_per_point)
        self.agg_ok = True

    def __getattr__(self, name: str):     # looked up once per name (kept in __dict__)
        pdf = getattr(self._pdf, name)
        if name.startswith("draw_") or name in ("start_filter", "stop_filter"):
            self.agg_ok = False         # drawn (or filtered) in the vector files only
        if name.startswith("draw_") or name in ("open_group", "close_group"):
            svg = getattr(self._svg, name)

            def both(*args, **kwargs):
                svg(*args, **kwargs)    # first: the PDF renderer may fill in a missing colour
                return pdf(*args, **kwargs)
            self.__dict__[name] = both
        else:
            self.__dict__[name] = pdf   # a question or a setting
        return self.__dict__[name]

    def _agg_gc(self, gc):
        """A copy of ``gc`` with its clip box and clip path in Agg's pixels."""
        from matplotlib.backend_bases import GraphicsContextBase
        from matplotlib.transforms import TransformedPath
        out = GraphicsContextBase()
        out.copy_properties(gc)
        box = gc.get_clip_rectangle()
        if box is not None:
            out.set_clip_rectangle(box.transformed(self._scale))
        path, transform = gc.get_clip_path()
        if path is not None:
            out.set_clip_path(TransformedPath(path, transform + self._scale))
        return out

    def draw_path(self, gc, path, transform, rgbFace=None):
        self._svg.draw_path(gc, path, transform, rgbFace)
        self._pdf.draw_path(gc, path, transform, rgbFace)
        self._agg.draw_path(self._agg_gc(gc), path, transform + self._scale, rgbFace)

    def draw_markers(self, gc, marker_path, marker_trans, path, trans, rgbFace=None):
        self._svg.draw_markers(gc, marker_path, marker_trans, path, trans, rgbFace)
        self._pdf.draw_markers(gc, marker_path, marker_trans, path, trans, rgbFace)
        self._agg.draw_markers(self._agg_gc(gc), marker_path, marker_trans + self._scale, path,
                               trans + self._scale, rgbFace)

    def draw_path_collection(self, gc, master_transform, paths, all_transforms, offsets,
                             offset_trans, *rest, **kwargs):
        # each path: all_transforms[i], then master_transform, then shifted by its offset
        # through offset_trans; scaling the last two scales the whole
        for renderer in (self._svg, self._pdf):
            renderer.draw_path_collection(gc, master_transform, paths, all_transforms, offsets,
                                          offset_trans, *rest, **kwargs)
        self._agg.draw_path_collection(self._agg_gc(gc), master_transform + self._scale, paths,
                                       all_transforms, offsets, offset_trans + self._scale,
                                       *rest, **kwargs)

    def draw_quad_mesh(self, gc, master_transform, mesh_width, mesh_height, coordinates,
                       offsets, offset_trans, *rest):
        for renderer in (self._svg, self._pdf):
            renderer.draw_quad_mesh(gc, master_transform, mesh_width, mesh_height, coordinates,
                                    offsets, offset_trans, *rest)
        self._agg.draw_quad_mesh(self._agg_gc(gc), master_transform + self._scale, mesh_width,
                                 mesh_height, coordinates, offsets, offset_trans + self._scale,
                                 *rest)

    def draw_gouraud_triangles(self, gc, triangles_array, colors_array, transform):
        self._svg.draw_gouraud_triangles(gc, triangles_array, colors_array, transform)
        self._pdf.draw_gouraud_triangles(gc, triangles_array, colors_array, transform)
        self._agg.draw_gouraud_triangles(self._agg_gc(gc), triangles_array, colors_array,
                                         transform + self._scale)

    # Text arrives placed for the PDF (y up: its flipy() is False); SVG's and Agg's y runs down.
    def draw_text(self, gc, x, y, s, prop, angle, ismath=False, mtext=None):
        self._svg.draw_text(gc, x, self._svg.height - y, s, prop, angle, ismath, mtext)
        self._pdf.draw_text(gc, x, y, s, prop, angle, ismath, mtext)
        if ismath == "TeX":
            self.agg_ok = False
        else:
            self._agg.draw_text(self._agg_gc(gc), x * self._k, self._agg.height - y * self._k,
                                s, prop, angle, ismath, mtext)

    def draw_tex(self, gc, x, y, s, prop, angle, *, mtext=None):
        self.agg_ok = False
        self._svg.draw_tex(gc, x, self._svg.height - y, s, prop, angle, mtext=mtext)
        self._pdf.draw_tex(gc, x, y, s, prop, angle, mtext=mtext)

    def finalize(self):
        self._svg.finalize()
        self._pdf.finalize()


def _png_base64(rgb: np.ndarray) -> str:
    """Pixels as a palette PNG, base64."""
    from PIL import Image           # matplotlib's own dependency
    image = Image.fromarray(rgb)
    # 64 colours without dithering: line art loses nothing visible and three quarters of its
    # bytes (octree: a tenth of median cut's time)
    small = image.quantize(colors=64, method=Image.Quantize.FASTOCTREE, dither=Image.Dither.NONE)
    out = io.BytesIO()
    small.save(out, format="png")
    return base64.b64encode(out.getvalue()).decode("ascii")


def _draw(fig: Figure, dpi: int) -> tuple[str, int, int, bytes, bytes]:
    """The figure drawn once (:class:`_ThreeRenderers`): the PNG at ``dpi`` (base64, width and
    height in pixels), the SVG and the PDF (no date in either; ``SOURCE_DATE_EPOCH`` as the
    PDF's if set)."""
    from matplotlib.backends.backend_agg import RendererAgg
    from matplotlib.backends.backend_mixed import MixedModeRenderer
    from matplotlib.backends.backend_pdf import PdfFile, RendererPdf
    from matplotlib.backends.backend_svg import RendererSVG
    date = source_date()
    width_in, height_in = fig.get_size_inches()
    svg_text, pdf_data = io.StringIO(), io.BytesIO()
    old_dpi = fig.dpi
    try:
        fig.dpi = dpi
        width_px, height_px = fig.canvas.get_width_height(physical=True)   # as Agg's canvas
        fig.dpi = 72
        pdf_file = PdfFile(pdf_data, metadata={"CreationDate": date, "ModDate": date})
        pdf_file.newPage(width_in, height_in)
        pdf = RendererPdf(pdf_file, VECTOR_IMAGE_DPI, height_in, width_in)
        svg = RendererSVG(width_in * 72, height_in * 72, svg_text, image_dpi=VECTOR_IMAGE_DPI,
                          metadata={"Date": None})
        agg = RendererAgg(width_px, height_px, dpi)
        agg.clear()
        three = _ThreeRenderers(svg, pdf, agg, dpi / 72)
        renderer = MixedModeRenderer(fig, width_in, height_in, VECTOR_IMAGE_DPI, three)
        fig.draw(renderer)
        renderer.finalize()
        pdf_file.finalize()
        pdf_file.close()
        if not three.agg_ok:        # the PNG on its own, as matplotlib draws it
            fig.dpi = dpi
            fig.canvas.draw()
            agg = fig.canvas.get_renderer()
    finally:
        fig.dpi = old_dpi
    rgb = np.asarray(agg.buffer_rgba())[..., :3]
    return (_png_base64(rgb), rgb.shape[1], rgb.shape[0], svg_text.getvalue().encode("utf-8"),
            pdf_data.getvalue())


def _fewer_ticks(fig: Figure) -> None:
    """At most about five labelled ticks on an axis that matplotlib places by itself (its
    AutoLocator picks up to ten on a long axis): legible at the displayed size, and tick text
    is most of a figure's drawing time."""
    from matplotlib.ticker import AutoLocator, MaxNLocator
    for ax in fig.axes:
        for axis in (ax.xaxis, ax.yaxis):
            locator = axis.get_major_locator()
            if type(locator) is AutoLocator and locator._nbins == "auto":  # not set by hand
                axis.set_major_locator(MaxNLocator(nbins=5, steps=[1, 2, 2.5, 5, 10]))


def _inside(low: float, high: float, value: float) -> bool:
    """``value`` within [low, high] up to rounding (matplotlib's test for a tick to be drawn)."""
    slack = (high - low) * 1e-10
    return low - slack <= value <= high + slack


def _freeze_ticks(fig: Figure) -> None:
    """Fix every axis's ticks and tick labels, before the first draw, at those it would draw:
    the locations its locator gives inside the view, labelled as its formatter labels all of
    them. The layout engine and the draw then neither locate nor format again, and no tick is
    made for a location outside the view (matplotlib makes one for each: a tenth of a figure's
    time)."""
    from matplotlib.ticker import FixedFormatter, FixedLocator, NullLocator
    for ax in fig.axes:
        for axis in (ax.xaxis, ax.yaxis):
            transform = axis.get_transform()
            low, high = sorted(float(v) for v in transform.transform(
                np.asarray(axis.get_view_interval(), dtype=float)))
            for which in ("major", "minor"):
                locator = getattr(axis, f"get_{which}_locator")()
                if isinstance(locator, NullLocator):
                    continue
                formatter = getattr(axis, f"get_{which}_formatter")()
                locs = [float(v) for v in getattr(axis, f"get_{which}ticklocs")()]
                labels = formatter.format_ticks(locs)
                shown = [i for i, v in enumerate(transform.transform(np.asarray(locs, dtype=float))
                                                 if locs else []) if _inside(low, high, v)]
                fixed = FixedFormatter([labels[i] for i in shown])
                fixed.set_offset_string(formatter.get_offset())
                getattr(axis, f"set_{which}_locator")(FixedLocator([locs[i] for i in shown]))
                getattr(axis, f"set_{which}_formatter")(fixed)


class Report:
    """What a report section is given: the study's processed tables and the figure and table
    builders.

    Parameters
    ----------
    tables : Tables
        The study's processed tables.
    csv_href : str
        The relative link from the report to the processed folder (``../../processed/<study>``
        in the default layout), ending without a slash.
    definitions : callable, optional
        ``definitions(table, column)`` → the column's definition from docs/methods.md, or None.
    """

    def __init__(self, tables: Tables, csv_href: str = "",
                 definitions: Callable[[str | None, str], str | None] | None = None):
        self.tables = tables
        # quoted and escaped once: a study name may hold ' # % & or spaces
        self.csv_href = html.escape(urllib.parse.quote(csv_href.rstrip("/")), quote=True)
        self.definitions = definitions or (lambda table, column: None)
        self.figures: list[FigureFile] = []
        self._subjects: list[str] | None = None

    # --- the processed tables -------------------------------------------------------------
    def get(self, name: str) -> pd.DataFrame | None:
        return self.tables.get(name)

    def settings(self) -> dict:
        return self.tables.settings()

    def document(self, name: str) -> dict:
        return self.tables.document(name)

    # --- subjects ---------------------------------------------------------------------------
    def subjects(self) -> list[str]:
        """The study's subjects in inventory order."""
        if self._subjects is None:
            inventory = self.get("inventory")
            self._subjects = ([] if inventory is None else
                              [str(s) for s in dict.fromkeys(inventory["subject"])])
        return self._subjects

    def subject_colour(self, subject: str) -> str:
        """The subject's colour, the same in every figure of the report."""
        subjects = self.subjects()
        if subject not in subjects:     # not in the inventory: the next colour, kept
            subjects.append(subject)
        return SUBJECT_PALETTE[subjects.index(subject) % len(SUBJECT_PALETTE)]

    # --- builders -----------------------------------------------------------------------------
    def figure(self, fig: Figure, name: str, caption: str, dpi: int = 90) -> str:
        """A numbered ``<figure>``: the PNG embedded, SVG and PDF kept for ``figures/``.

        ``name`` is a file-name stem (letters, digits and '-'); ``caption`` is HTML-escaped
        text saying what is shown, its units and n (backticks become code)."""
        plt = pyplot()
        local = len(self.figures) + 1
        _fewer_ticks(fig)
        _freeze_ticks(fig)          # before laying out: its tick labels are the drawn ones
        engine = fig.get_layout_engine()
        if engine is not None:      # lay out once, not once per file: a third of the time
            engine.execute(fig)
            fig.set_layout_engine(None)
        png, width, height, svg, pdf = _draw(fig, dpi)
        record = FigureFile(local, slug(name), caption, svg, pdf)
        plt.close(fig)
        self.figures.append(record)
        number, stem = _NUMBER.format(local), _STEM.format(local) + "-" + record.name
        files = (f"<a href='figures/{stem}.svg'>SVG</a>, "
                 f"<a href='figures/{stem}.pdf'>PDF</a>")
        return (f"<figure id='fig-{number}'><img alt='Figure {number}' width='{width}' "
                f"height='{height}' src='data:image/png;base64,{png}'><figcaption>"
                f"<b>Figure {number}.</b> {_code_spans(caption)} <span class='note'>({files})"
                "</span></figcaption></figure>")

    def table(self, frame: pd.DataFrame, name: str | None = None, caption: str | None = None,
              max_rows: int = 500, labels: dict[str, str] | None = None) -> str:
        """A table in its own scrolling box, with readable headers and rounded numbers.

        Parameters
        ----------
        frame : DataFrame
            What to show (its index is not shown).
        name : str, optional
            The processed table it comes from: its CSV is linked and its columns' definitions
            are the headers' tooltips.
        caption : str, optional
            Text above the table (HTML-escaped; backticks become code).
        max_rows : int
            Rows shown; the rest are in the CSV.
        labels : dict, optional
            Headers to use instead of :func:`column_label`'s.
        """
        labels = labels or {}
        shown = frame.head(max_rows).reset_index(drop=True)
        head = []
        for column in shown.columns:
            column = str(column)
            definition = self.definitions(name, column)
            tip = f"{column}: {definition}" if definition else column
            head.append(f"<th title='{html.escape(tip)}'>"
                        f"{html.escape(labels.get(column, column_label(column)))}</th>")
        cells = [format_values(shown[c], str(c)) for c in shown.columns]
        numeric = [pd.api.types.is_numeric_dtype(shown[c].dtype)
                   and not pd.api.types.is_bool_dtype(shown[c].dtype) for c in shown.columns]
        rows = []
        for i in range(len(shown)):
            rows.append("<tr>" + "".join(
                f"<td class='num'>{column[i]}</td>" if num else f"<td>{_code_spans(column[i])}</td>"
                for column, num in zip(cells, numeric)) + "</tr>")
        source = ""
        if name:
            more = (f"first {max_rows} of {len(frame)} rows; " if len(frame) > max_rows else "")
            source = (f"<p class='table-source'>{more}table <a href='{self.csv_href}/{name}.csv'>"
                      f"{name}.csv</a></p>")
        elif len(frame) > max_rows:
            source = f"<p class='table-source'>First {max_rows} of {len(frame)} rows.</p>"
        title = f"<p class='table-caption'>{_code_spans(caption)}</p>" if caption else ""
        return (f"{title}<div class='table-scroll'><table class='data'><thead><tr>"
                f"{''.join(head)}</tr></thead><tbody>{''.join(rows)}</tbody></table></div>"
                f"{source}")
