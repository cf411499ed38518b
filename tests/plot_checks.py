"""Checks on saved figures and on matplotlib figures, shared by the plot tests."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np


def assert_real_picture(path: Path, min_side: int = 300) -> None:
    """A PNG of a sensible size with content drawn on it (not a blank canvas)."""
    import matplotlib.image as mpimg

    data = Path(path).read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n", path
    img = mpimg.imread(path)[..., :3]
    assert img.shape[0] >= min_side and img.shape[1] >= min_side, (path, img.shape)
    assert img.std() > 0.05, path
    ink = (img < 0.9).any(axis=-1).mean()  # share of pixels that are not (near) white
    assert 0.03 < ink < 0.9, (path, ink)


def data_artists(ax) -> list:
    """Every artist of the axes that shows data (lines, collections, patches)."""
    out = [ln for ln in ax.lines if len(np.atleast_1d(ln.get_xdata())) > 0]
    out += [c for c in ax.collections if len(c.get_paths()) or len(c.get_offsets())]
    out += list(ax.patches)
    return out


def assert_every_series_in_legend(fig) -> None:
    """Each data artist carries a label, and every label is an entry of a legend."""
    texts = set()
    for ax in fig.axes:
        leg = ax.get_legend()
        if leg is not None:
            texts |= {t.get_text() for t in leg.get_texts()}
    checked = 0
    for ax in fig.axes:
        if ax.get_label() == "<colorbar>":
            continue
        for a in data_artists(ax):
            label = a.get_label()
            assert label and not label.startswith("_"), (ax.get_title(), a)
            assert label in texts, (label, sorted(texts))
            checked += 1
    assert checked > 0


def assert_labels_do_not_collide(fig) -> list:
    """Time labels: one per snapshot at most, no two overlapping in display coordinates.

    Returns the placed labels.
    """
    renderer = fig.canvas.get_renderer()
    labels = [t for t in fig.time_labels if t is not None]
    assert labels, "no time label placed"
    texts = [t.get_text() for t in labels]
    assert len(set(texts)) == len(texts), texts
    boxes = [t.get_window_extent(renderer) for t in labels]
    for (i, a), (j, b) in itertools.combinations(enumerate(boxes), 2):
        assert not a.overlaps(b), (texts[i], texts[j])
    ax = labels[0].axes
    frame = ax.get_window_extent(renderer)
    for t, b in zip(texts, boxes, strict=True):
        assert frame.x0 <= b.x0 and b.x1 <= frame.x1 and frame.y0 <= b.y0 and b.y1 <= frame.y1, t
    return labels
