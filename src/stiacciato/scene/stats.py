"""Per-region pixel facts the scene needs, gathered in a few passes over the label map.

Classification, default contacts and reference points all ask the same few questions of a
region's pixels (its bounding box, its lowest row, whether it meets the horizon); answering
them once, per label, keeps the 24-megapixel case to whole-image passes in C.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from ..job.model import Point

ROWS_PER_CHUNK = 1024


@dataclass(frozen=True)
class RegionStats:
    index: int
    pixels: int
    xmin: int
    xmax: int
    ymin: int
    ymax: int
    centroid: Point
    bottom_x: float              # mean x of the pixels in the lowest row (ymax)
    bbox: tuple[slice, slice]    # rows, columns (for the few scans that need the pixels)

    def mean_in_column(self, labels: np.ndarray, x: int) -> float:
        col = labels[self.bbox[0], x] == self.index
        return float(np.flatnonzero(col).mean() + self.ymin)

    def mean_in_row(self, labels: np.ndarray, y: int) -> float:
        row = labels[y, self.bbox[1]] == self.index
        return float(np.flatnonzero(row).mean() + self.xmin)

    def column_bottoms(self, labels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(x, lowest y) of every column the region occupies: where its tangent rays touch."""
        mask = labels[self.bbox] == self.index
        has = mask.any(axis=0)
        lowest = mask.shape[0] - 1 - np.argmax(mask[::-1], axis=0)
        xs = np.arange(self.xmin, self.xmax + 1)[has]
        return xs.astype(np.float64), (lowest[has] + self.ymin).astype(np.float64)


def gather(labels: np.ndarray, count: int) -> list[RegionStats | None]:
    """Stats for labels 1..count (None for a label with no visible pixel)."""
    pixels = np.zeros(count + 1, dtype=np.int64)
    sum_x = np.zeros(count + 1)
    sum_y = np.zeros(count + 1)
    cols = np.arange(labels.shape[1], dtype=np.float64)
    for r0 in range(0, labels.shape[0], ROWS_PER_CHUNK):
        chunk = labels[r0:r0 + ROWS_PER_CHUNK]
        flat = chunk.ravel()
        n = np.bincount(flat, minlength=count + 1)
        pixels += n
        sum_x += np.bincount(flat, weights=np.broadcast_to(cols, chunk.shape).ravel(),
                             minlength=count + 1)
        ys = np.repeat(np.arange(r0, r0 + chunk.shape[0], dtype=np.float64), chunk.shape[1])
        sum_y += np.bincount(flat, weights=ys, minlength=count + 1)
    slices = ndimage.find_objects(labels, max_label=count)
    out: list[RegionStats | None] = []
    for k in range(1, count + 1):
        slc = slices[k - 1]
        if slc is None or pixels[k] == 0:
            out.append(None)
            continue
        ymin, ymax = slc[0].start, slc[0].stop - 1
        xmin, xmax = slc[1].start, slc[1].stop - 1
        bottom = np.flatnonzero(labels[ymax, slc[1]] == k)
        out.append(RegionStats(
            index=k, pixels=int(pixels[k]), xmin=xmin, xmax=xmax, ymin=ymin, ymax=ymax,
            centroid=(float(sum_x[k] / pixels[k]), float(sum_y[k] / pixels[k])),
            bottom_x=float(bottom.mean() + xmin), bbox=slc,
        ))
    return out


def labels_in_row(labels: np.ndarray, y: int) -> set[int]:
    if not 0 <= y < labels.shape[0]:
        return set()
    return set(np.unique(labels[y]).tolist()) - {0}


def labels_in_column(labels: np.ndarray, x: int) -> set[int]:
    if not 0 <= x < labels.shape[1]:
        return set()
    return set(np.unique(labels[:, x]).tolist()) - {0}
