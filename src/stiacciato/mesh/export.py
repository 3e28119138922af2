"""Binary STL and 3MF, both in millimetres, written atomically.

STL because every slicer and CAM program reads it; 3MF because it states its unit
(`unit="millimeter"`) and keeps the indexed mesh, so nobody has to guess the scale or weld
vertices. The 3MF is the minimal core-spec package: [Content_Types].xml, _rels/.rels and
3D/3dmodel.model.
"""

from __future__ import annotations

import io
import zipfile
from pathlib import Path
from xml.sax.saxutils import escape

import numpy as np

from ..files import atomic_path

_STL_DTYPE = np.dtype([("normal", "<f4", 3), ("v", "<f4", (3, 3)), ("attr", "<u2")])


def write_stl(path: str | Path, verts: np.ndarray, faces: np.ndarray,
              name: str = "stiacciato relief") -> None:
    v = np.asarray(verts, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    tri = v[f]
    nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    length = np.linalg.norm(nrm, axis=1, keepdims=True)
    nrm = np.divide(nrm, length, out=np.zeros_like(nrm), where=length > 0)
    rec = np.zeros(f.shape[0], dtype=_STL_DTYPE)
    rec["normal"] = nrm
    rec["v"] = tri
    header = f"{name} (binary STL, millimetres)".encode("ascii", "replace")[:80].ljust(80, b" ")
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            fh.write(header)
            fh.write(np.uint32(f.shape[0]).tobytes())
            fh.write(rec.tobytes())


def read_stl(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Binary STL -> welded (vertices float64, faces int64): exact float32 coordinates merge."""
    data = Path(path).read_bytes()
    n = int(np.frombuffer(data, dtype="<u4", count=1, offset=80)[0])
    rec = np.frombuffer(data, dtype=_STL_DTYPE, count=n, offset=84)
    pts = rec["v"].reshape(-1, 3)
    uniq, inv = np.unique(pts, axis=0, return_inverse=True)
    return uniq.astype(np.float64), inv.reshape(-1, 3).astype(np.int64)


_ZIP_DATE = (1980, 1, 1, 0, 0, 0)
_CONTENT_TYPES = """<?xml version="1.0" encoding="UTF-8"?>
<Types xmlns="http://schemas.openxmlformats.org/package/2006/content-types">
<Default Extension="rels" ContentType="application/vnd.openxmlformats-package.relationships+xml"/>
<Default Extension="model" ContentType="application/vnd.ms-package.3dmanufacturing-3dmodel+xml"/>
</Types>
"""
_RELS = """<?xml version="1.0" encoding="UTF-8"?>
<Relationships xmlns="http://schemas.openxmlformats.org/package/2006/relationships">
<Relationship Target="/3D/3dmodel.model" Id="rel0" Type="http://schemas.microsoft.com/3dmanufacturing/2013/01/3dmodel"/>
</Relationships>
"""


def write_3mf(path: str | Path, verts: np.ndarray, faces: np.ndarray,
              title: str = "stiacciato relief") -> None:
    v = np.asarray(verts, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    buf = io.StringIO()
    buf.write('<?xml version="1.0" encoding="UTF-8"?>\n'
              '<model unit="millimeter" xml:lang="en-US" '
              'xmlns="http://schemas.microsoft.com/3dmanufacturing/core/2015/02">\n'
              f'<metadata name="Title">{escape(title)}</metadata>\n'
              '<metadata name="Application">stiacciato</metadata>\n'
              '<resources>\n<object id="1" type="model">\n<mesh>\n<vertices>\n')
    # %.6f: micrometre/1000 resolution, far below any machine's (and float32 STL's)
    np.savetxt(buf, v, fmt='<vertex x="%.6f" y="%.6f" z="%.6f"/>')
    buf.write("</vertices>\n<triangles>\n")
    np.savetxt(buf, f, fmt='<triangle v1="%d" v2="%d" v3="%d"/>')
    buf.write('</triangles>\n</mesh>\n</object>\n</resources>\n'
              '<build>\n<item objectid="1"/>\n</build>\n</model>\n')
    with atomic_path(path) as tmp:
        with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED) as zf:
            for name, text in (("[Content_Types].xml", _CONTENT_TYPES), ("_rels/.rels", _RELS),
                               ("3D/3dmodel.model", buf.getvalue())):
                # a fixed date (zip's earliest): the same mesh is the same file, byte for byte
                entry = zipfile.ZipInfo(name, date_time=_ZIP_DATE)
                entry.compress_type = zipfile.ZIP_DEFLATED
                entry.external_attr = 0o644 << 16
                zf.writestr(entry, text)
