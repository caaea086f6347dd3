"""The Agg canvas every figure is drawn on, and the one way figures are saved.

Figures are ``matplotlib.figure.Figure`` objects on a ``FigureCanvasAgg``, without pyplot: no window opens, nothing
is registered globally, and the caller's pyplot backend (a notebook's, say) is left alone. They are saved as PNG
through :func:`jaxavoid.core.files.atomic_write`, so an interrupted run leaves no half-written image.
"""

from __future__ import annotations

import io
from pathlib import Path

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from jaxavoid.core.files import atomic_write

DPI = 120


def new_figure(width: float, height: float, *, layout: str | None = "constrained") -> Figure:
    """A figure of ``width`` × ``height`` inches on its own Agg canvas, with matplotlib's ``layout`` engine."""
    figure = Figure(figsize=(width, height), layout=layout)
    FigureCanvasAgg(figure)
    return figure


def save(figure: Figure, path, dpi: int = DPI) -> Path:
    """Save ``figure`` as a PNG at ``path`` (its folder created if missing), atomically; returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=dpi)
    atomic_write(path, buffer.getvalue())
    return path
