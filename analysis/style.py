"""One style for every figure: a colour-blind-safe palette, sizes, and PNG + PDF output.

Colours are Okabe and Ito's palette (*Color Universal Design*, 2008), distinguishable
with every common colour-vision deficiency; each condition keeps its colour in every
figure. Figures are saved as PNG at :data:`DPI`, and on request (:func:`pdf_copies`,
``hsc-cosim analyze --pdf``) also as PDF (vector: lines and text stay sharp at any zoom;
dense scatters and rasters are embedded as images).
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from contextvars import ContextVar
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from hsc_cosim.scenario.conditions import CONDITIONS
from hsc_cosim.scenario.controllers import CONTROLLERS

DPI = 200
OKABE_ITO = {
    "orange": "#E69F00",
    "sky": "#56B4E9",
    "green": "#009E73",
    "yellow": "#F0E442",
    "blue": "#0072B2",
    "vermillion": "#D55E00",
    "purple": "#CC79A7",
    "black": "#000000",
}
CONDITION_COLOURS = {name: OKABE_ITO[c.colour] for name, c in CONDITIONS.items()}
CONDITION_LINES = {name: c.line_style for name, c in CONDITIONS.items()}
CONTROLLER_COLOURS = {name: OKABE_ITO[k.colour] for name, k in CONTROLLERS.items()}
PEDAL_COLOURS = {"accelerator": OKABE_ITO["orange"], "brake": OKABE_ITO["purple"]}
FAILURE_STYLE = {"color": "black", "ls": "--", "lw": 0.9}
COLLISION_STYLE = {"marker": "X", "color": "black", "s": 36, "zorder": 5}
RC = {
    "font.size": 8,
    "axes.titlesize": 9,
    "axes.labelsize": 8,
    "legend.fontsize": 7,
    "xtick.labelsize": 7,
    "ytick.labelsize": 7,
    "axes.spines.top": False,
    "axes.spines.right": False,
    "axes.grid": True,
    "grid.alpha": 0.25,
    "grid.linewidth": 0.5,
    "lines.linewidth": 0.9,
    "savefig.bbox": "tight",
    "pdf.fonttype": 42,
    "figure.constrained_layout.use": True,
}


plt.rcParams.update(RC)  # the analysis's own processes draw only in this style


_PDF = ContextVar("pdf_copies", default=False)


@contextlib.contextmanager
def pdf_copies(wanted: bool) -> Iterator[None]:
    """Within the block, :func:`save_figure` also writes each figure as PDF if ``wanted``
    (drawing a PDF costs about half a figure's time)."""
    token = _PDF.set(wanted)
    try:
        yield
    finally:
        _PDF.reset(token)


def pdf_wanted() -> bool:
    """Whether :func:`save_figure` writes PDF copies here (:func:`pdf_copies`)."""
    return _PDF.get()


def save_figure(fig: plt.Figure, png: Path) -> Path:
    """Write ``png`` (at :data:`DPI`), and the same figure as PDF beside it within
    :func:`pdf_copies`; return ``png``."""
    png = Path(png)
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=DPI)
    if pdf_wanted():
        fig.savefig(png.with_suffix(".pdf"))
    plt.close(fig)
    return png
