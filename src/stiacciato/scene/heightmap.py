"""Assembling G: solve every region's plane in dependency order, then paint (paper 2.4-2.6).

Solving needs only per-region facts (stats.py); painting is one vectorised pass over the label
map in row bands, from per-label coefficients, so memory stays bounded at 24 megapixels.
"""

from __future__ import annotations

import numpy as np

from ..errors import StiacciatoError
from ..job.model import Job, Point, RegionSpec
from . import planes, slivers, stats as stats_mod
from .classify import classify, nearest
from .contacts import below_lowest, farthest_from_v, trapezoid_corner
from .hierarchy import depths, solve_order
from .model import Heightmap, Plane

ROWS_PER_BAND = 512


def solve(job: Job, vp: Point) -> tuple[tuple[Plane, ...], list[planes.PlaneFunction]]:
    """Every region's plane, in label order, with its plane function."""
    labels = job.labels
    names = list(job.names)
    specs: dict[str, RegionSpec] = {s.label: s for s in job.regions}
    index = {n: i + 1 for i, n in enumerate(names)}
    st = stats_mod.gather(labels, len(names))
    mains = [s.label for s in job.regions if s.main]
    toml = job.config.path      # every region refusal names the job.toml holding its table
    if not names:
        from ..job.loader import NO_REGIONS

        if job.config.labelme is not None:
            raise StiacciatoError(NO_REGIONS, file=job.config.labelme)
        raise StiacciatoError("has no regions: every pixel is 0 (unlabelled)",
                              file=job.config.labels)
    if not mains:
        raise StiacciatoError("no main plane: mark the ground's region with main = true",
                              file=toml)

    def stats_of(label: str) -> stats_mod.RegionStats:
        s = st[index[label] - 1]
        if s is None:
            raise StiacciatoError("has no visible pixel (later shapes cover it entirely, or it "
                                  "lies outside the picture)", file=toml, region=label)
        return s

    def owner_at(label: str, point: Point) -> str | None:
        """The region whose grey `height_at` reads; None on background, whose grey is 0 (legal
        by the spec; the report's warnings name the region it leaves flat)."""
        x, y = nearest(point[0]), nearest(point[1])
        if not (0 <= y < labels.shape[0] and 0 <= x < labels.shape[1]):
            raise StiacciatoError(f"height_at {list(point)} lies outside the image", file=toml,
                                  region=label)
        k = int(labels[y, x])
        if k == 0:
            return None
        if names[k - 1] == label:
            raise StiacciatoError(f"height_at {list(point)} lies on the region itself",
                                  file=toml, region=label)
        return names[k - 1]

    depends: dict[str, str | None] = {}
    masters: dict[str, str | None] = {}
    height_from: dict[str, str | None] = {}
    for label in names:
        spec = specs[label]
        masters[label] = spec.on
        if spec.height_at is not None:
            height_from[label] = owner_at(label, spec.height_at)
        depends[label] = spec.on or height_from.get(label)
    order = solve_order(depends, names, file=toml)
    depth = depths(masters, order)

    horizon = stats_mod.labels_in_row(labels, nearest(vp[1]))
    vertical = stats_mod.labels_in_column(labels, nearest(vp[0]))
    functions: dict[str, planes.PlaneFunction] = {}
    solved: dict[str, Plane] = {}
    for label in order:
        spec = specs[label]
        if not (spec.main or spec.on or spec.height is not None or spec.height_at is not None):
            why = "has no table in job.toml" if not spec.declared else "touches nothing and has no height"
            raise StiacciatoError(f"{why}: give it main = true, on = \"MASTER\", height = G or "
                                  "height_at = [x, y]", file=toml, region=label)
        s = stats_of(label)
        ptype, how = classify(spec, s, vp, index[label] in horizon, index[label] in vertical,
                              file=toml)
        kind = ptype.split("-")[0]
        contact: Point | None = None
        if spec.main:
            kind = "main"
            reference, g_ref = (s.bottom_x, float(s.ymax)), 1.0
        elif spec.on is not None:
            master = specs[spec.on]
            if spec.contact is not None:
                contact = spec.contact
            elif kind == "frontal":
                contact = below_lowest(s)
            elif kind == "vertical" and master.main:
                contact = trapezoid_corner(s, labels, vp, ptype.split("-")[1], label, file=toml)
            else:
                raise StiacciatoError(
                    f"is a {ptype} plane on '{spec.on}'"
                    f"{' (not the main plane)' if not master.main else ''}: no rule gives its contact "
                    "point, so give contact = [x, y]", file=toml, region=label)
            reference, g_ref = contact, functions[spec.on](*contact)
        elif spec.height is not None:
            reference, g_ref = farthest_from_v(s, labels, ptype), spec.height
        else:  # height_at
            owner = height_from[label]
            x, y = nearest(spec.height_at[0]), nearest(spec.height_at[1])
            g_ref = 0.0 if owner is None else min(1.0, max(0.0, functions[owner](float(x),
                                                                                  float(y))))
            reference = farthest_from_v(s, labels, ptype)
        fn = planes.make(kind, vp, reference, g_ref, label, file=toml)
        functions[label] = fn
        solved[label] = Plane(label=label, index=index[label], type=ptype, classified=how,
                              master=spec.on, contact=contact, reference=reference,
                              g_ref=float(g_ref), depth=depth[label], pixels=s.pixels,
                              main=spec.main)
    return tuple(solved[n] for n in names), [functions[n] for n in names]


def assemble(labels: np.ndarray, vp: Point, functions: list[planes.PlaneFunction]
             ) -> tuple[np.ndarray, np.ndarray]:
    """G float32 and the per-label count of clipped pixels, in bounded row bands."""
    count = len(functions)
    coeff = np.zeros((4, count + 1))
    for k, fn in enumerate(functions, start=1):
        coeff[:, k] = fn.coefficients()
    a, b, d, c = coeff
    xv, yv = vp
    rows, cols = labels.shape
    adx = np.abs(np.arange(cols, dtype=np.float64) - xv)[None, :]
    g = np.empty((rows, cols), dtype=np.float32)
    clipped = np.zeros(count + 1, dtype=np.int64)
    for r0 in range(0, rows, ROWS_PER_BAND):
        lab = labels[r0:r0 + ROWS_PER_BAND]
        dy = (np.arange(r0, r0 + lab.shape[0], dtype=np.float64) - yv)[:, None]
        band = a[lab] * adx
        band += b[lab] * np.abs(dy)
        band += d[lab] * dy
        band += c[lab]
        out = (band < 0.0) | (band > 1.0)
        clipped += np.bincount(lab[out], minlength=count + 1)
        np.clip(band, 0.0, 1.0, out=band)
        g[r0:r0 + lab.shape[0]] = band
    return g, clipped


def build(job: Job, vp: Point) -> Heightmap:
    """The heightmap of a job whose vanishing point is known."""
    planes_, functions = solve(job, vp)
    g, clipped = assemble(job.labels, vp, functions)
    background = int(np.count_nonzero(job.labels == 0))
    regions = {}
    for p in planes_:
        regions[p.label] = {
            "type": p.type, "classified": p.classified, "master": p.master,
            "contact": _pt(p.contact), "reference": _pt(p.reference), "g_ref": p.g_ref,
            "depth": p.depth, "pixels": p.pixels, "clipped_pixels": int(clipped[p.index]),
            "main": p.main,
        }
    report = {"vanishing_point": [vp[0], vp[1]], "regions": regions,
              "background_pixels": background,
              "image_size": [int(job.labels.shape[1]), int(job.labels.shape[0])],
              "warnings": list(job.warnings) + _flattened(planes_, clipped, job)
              + _far_contacts(job) + slivers.warnings(job.labels, job.names)}
    return Heightmap(g=g, labels=job.labels, planes=planes_, vanishing_point=vp, report=report)


def _flattened(planes_: tuple[Plane, ...], clipped: np.ndarray, job: Job) -> list[str]:
    """Regions the spec's clipping leaves with no relief: a reference grey at or below 0 (a
    contact at or beyond the horizon, a master plane above it, a `height_at` on background) puts
    the whole region at the background's level, which is legal and almost always an annotation
    slip."""
    out = []
    specs = {s.label: s for s in job.regions}
    for p in planes_:
        if p.g_ref <= 0.0 and p.pixels:
            n = int(clipped[p.index])
            at = specs[p.label].height_at
            hint = (f"its height_at [{at[0]:g}, {at[1]:g}] reads grey 0 there (background, or "
                    "a region at the horizon): point it at a region nearer the viewer"
                    if at is not None else "check its contact, its master or the vanishing point")
            out.append(f"region '{p.label}' has reference grey {p.g_ref:.4g} at {_where(p)}: "
                       f"all its {p.pixels} pixels lie at the background's level"
                       + (f" ({n} clipped to 0)" if n else "") + f", so it has no relief: {hint}")
    return out


def _far_contacts(job: Job) -> list[str]:
    """Contacts farther outside the picture than its own size: legal (the spec bounds no
    contact, and the master's function is evaluated anywhere), but there a contact is almost
    always a mistyped coordinate (6000 for 600), setting the region's grey from a point nowhere
    near it. A little outside is common: the frame cuts a figure's feet."""
    height, width = job.labels.shape
    out = []
    for spec in job.regions:
        if spec.contact is None:
            continue
        x, y = spec.contact
        far = []
        if not -width <= x <= 2 * width:
            far.append(f"x = {x:g} is beyond {-width}..{2 * width}")
        if not -height <= y <= 2 * height:
            far.append(f"y = {y:g} is beyond {-height}..{2 * height}")
        if far:
            out.append(f"region '{spec.label}': contact [{x:g}, {y:g}] lies farther outside the "
                       f"{width}x{height} picture than its own size ({' and '.join(far)}): a "
                       "mistyped coordinate?")
    return out


def _where(p: Plane) -> str:
    pt = p.contact if p.contact is not None else p.reference
    return "its reference point" if pt is None else f"({pt[0]:.1f}, {pt[1]:.1f})"


def _pt(p: Point | None) -> list[float] | None:
    return None if p is None else [float(p[0]), float(p[1])]


__all__ = ["solve", "assemble", "build"]
