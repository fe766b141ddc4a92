"""All-hexahedral O-grid cylinder for the triaxial tests of paper §4.1 and §4.2.

Geometry (paper §4.1): diameter 1 cm, height 2.3 cm, linear hexahedra of about
h_x = h_y = 0.15 cm and h_z = 0.14 cm. The axis is z; the bottom is z = 0, the top z = height.

Layout of a cross-section: a central square block of half-side ``a = core_ratio * R`` and four
outer blocks between the square and the circle (an O-grid). Every block is transfinite and the
quadrilaterals are extruded into layers of hexahedra (gmsh geo kernel, see
../shared/notes/stack-facts.md). The square has ``n_core`` cells per side (even, so that node
lines lie on the planes x = 0 and y = 0), each quarter of the circle has ``n_core`` cells too,
and the outer blocks have ``n_radial`` cells across. The sides of the square bulge outwards
(circular arcs whose midpoints sit at ``a (1 + core_bulge)``): with straight sides the cells at
the corners of the square have a 135° angle (scaled Jacobian 0.707); the default bulge 0.15
raises the minimum scaled Jacobian to 0.85 (with the 48° band: 0.45 instead of 0.37).
Counts from the target sizes::

    n_core   = even integer >= 2 nearest to (pi R / 2 + 2 a) / (2 h_xy)   # mean of arc and side
    n_radial = max(1, round((R - a (1 + sqrt 2) / 2) / h_xy))             # mean radial gap
    n_layers = max(1, round(height / h_z))

The lateral boundary is the inscribed polygon with ``4 n_core`` sides, so the volume is
``(N/2) R^2 sin(2 pi/N) H`` exactly, ``pi R^2 H`` to O(h^2).

Shear-band variant (paper §4.2.1, Fig. 8b): the layers in a band through the centre are
inclined at ``angle_deg`` (48°) to the horizontal in the x–z plane, and grade back to flat
layers at the top and bottom. The regular O-grid is built in reference coordinates (x, y, ζ)
and every node is moved vertically::

    z = ζ + w(ζ) tan(θ) x,     w = 1 on the band layers, linear down to 0 at ζ = 0 and ζ = H.

Inside the band the cells are sheared copies of the regular ones: their layer planes are
``z - z_c = tan(θ) x + const`` and their lateral edges stay vertical; the inclination of the node planes grows by equal steps from
the bottom (flat) to the band and falls back to the top (flat). The map is monotone in ζ as
long as ``tan(θ) R / L < 1`` for both ramp lengths L, which is checked (the ratio is the
vertical squeeze of the most compressed cells). Cells are tagged by the reference layer they
come from: the band is the set of whole layers whose mid-height ζ lies within
``thickness / (2 cos θ)`` of ``z_c``, i.e. whose centroid is within ``thickness / 2`` of the
inclined mid-plane. Lateral nodes stay on the circle, bottom and top stay flat.

Tags: cells 1 (no band), or 1 = outside, 2 = inside the band; facets bottom = 1, top = 2,
lateral = 3.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import sys
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from .tags import BAND, BOTTOM, LATERAL, OUTSIDE, TOP

# Largest vertical squeeze tan(θ) R / L accepted in the ramps of the band map (1 = degenerate).
MAX_SQUEEZE = 0.9


class MeshError(RuntimeError):
    """A mesh could not be built or read; the message says which file or parameter and why."""


@dataclass(frozen=True)
class MeshSize:
    """Target element sizes in cm: in-plane ``h_xy`` and axial ``h_z``."""

    h_xy: float
    h_z: float


# Paper §4.1/§4.2.1: h_x = h_y = 0.15 cm, h_z = 0.14 cm -> 4 x 4 core, 1 radial, 16 layers.
PAPER = MeshSize(h_xy=0.15, h_z=0.14)
# For tests: the same cross-section (16 boundary segments) and 8 layers of 0.2875 cm (256 cells).
COARSE = MeshSize(h_xy=0.2, h_z=0.3)


@dataclass(frozen=True)
class BandSpec:
    """Band of inclined element layers where the shear band forms (paper §4.2.1).

    angle_deg: inclination of the layers to the horizontal, in the x–z plane (paper: 48°);
        the band's mid-plane is ``z - z_centre = tan(angle) x``.
    thickness: thickness of the band measured normal to its plane, in cm. The paper gives no
        value; 0.4 cm (about 10-15 grain diameters of Hostun sand, 4 layers at h_z = 0.14)
        is our default. The band is rounded to whole layers (see ``CylinderInfo``).
    z_centre: height of the mid-plane on the axis x = 0; None = mid-height.
    """

    angle_deg: float = 48.0
    thickness: float = 0.4
    z_centre: float | None = None

    @property
    def tan(self) -> float:
        return math.tan(math.radians(self.angle_deg))

    @property
    def cos(self) -> float:
        return math.cos(math.radians(self.angle_deg))


PAPER_BAND = BandSpec()


@dataclass
class CylinderInfo:
    """What a cylinder mesh is made of: counts, sizes, band layers and (after meshing) quality."""

    diameter: float
    height: float
    core_half: float
    n_core: int
    n_radial: int
    n_layers: int
    core_bulge: float = 0.0
    band: BandSpec | None = None
    band_layers: tuple[int, int] | None = None  # [first, last+1) reference layers in the band
    quality: dict[str, float] = field(default_factory=dict)

    @property
    def radius(self) -> float:
        return 0.5 * self.diameter

    @property
    def dz(self) -> float:
        return self.height / self.n_layers

    @property
    def n_boundary_segments(self) -> int:
        return 4 * self.n_core

    @property
    def cells_per_layer(self) -> int:
        return self.n_core**2 + 4 * self.n_core * self.n_radial

    @property
    def n_cells(self) -> int:
        return self.cells_per_layer * self.n_layers

    @property
    def n_nodes(self) -> int:
        return ((self.n_core + 1) ** 2 + 4 * self.n_core * self.n_radial) * (self.n_layers + 1)

    @property
    def n_band_cells(self) -> int:
        if self.band_layers is None:
            return 0
        return self.cells_per_layer * (self.band_layers[1] - self.band_layers[0])

    @property
    def band_zeta(self) -> tuple[float, float] | None:
        """Reference heights [ζ_a, ζ_b] bounding the band layers."""
        if self.band_layers is None:
            return None
        return self.band_layers[0] * self.dz, self.band_layers[1] * self.dz

    @property
    def band_thickness_effective(self) -> float | None:
        """Thickness normal to the band plane of the layers tagged as band."""
        if self.band is None or self.band_zeta is None:
            return None
        za, zb = self.band_zeta
        return (zb - za) * self.band.cos

    @property
    def max_squeeze(self) -> float:
        """tan(θ) R / L over both ramps: the vertical shortening of the most squeezed cells."""
        if self.band is None or self.band_zeta is None:
            return 0.0
        za, zb = self.band_zeta
        tr = abs(self.band.tan) * self.radius
        return max(tr / za, tr / (self.height - zb))

    @property
    def polygon_area(self) -> float:
        n = self.n_boundary_segments
        return 0.5 * n * self.radius**2 * math.sin(2 * math.pi / n)

    @property
    def polygon_perimeter(self) -> float:
        n = self.n_boundary_segments
        return 2 * n * self.radius * math.sin(math.pi / n)

    def sizes(self) -> dict[str, float]:
        """Element edge lengths (cm) of the cross-section and the layers."""
        r, a, nc, nr = self.radius, self.core_half, self.n_core, self.n_radial
        return {
            "core": 2 * a / nc,
            "arc": 2 * r * math.sin(math.pi / self.n_boundary_segments),
            "radial_axis": (r - a) / nr,
            "radial_diagonal": (r - a * math.sqrt(2)) / nr,
            "mean_in_plane": math.sqrt(self.polygon_area / self.cells_per_layer),
            "dz": self.dz,
        }

    def summary(self) -> str:
        s = self.sizes()
        lines = [
            f"cylinder D = {self.diameter:g} cm, H = {self.height:g} cm; O-grid core half-side "
            f"{self.core_half:.4g} cm",
            f"  counts: core {self.n_core} x {self.n_core}, radial {self.n_radial}, layers "
            f"{self.n_layers}; {self.cells_per_layer} cells per layer, {self.n_cells} hexahedra, "
            f"{self.n_nodes} nodes; boundary facets: bottom {self.cells_per_layer}, top "
            f"{self.cells_per_layer}, lateral {self.n_boundary_segments * self.n_layers}",
            f"  sizes (cm): core {s['core']:.4f}, boundary arc {s['arc']:.4f}, radial "
            f"{s['radial_diagonal']:.4f}-{s['radial_axis']:.4f}, mean in-plane "
            f"{s['mean_in_plane']:.4f}, dz {s['dz']:.4f}",
            f"  polygon with {self.n_boundary_segments} sides: volume / (pi R^2 H) = "
            f"{self.polygon_area / (math.pi * self.radius**2):.5f}",
        ]
        if self.band is not None and self.band_layers is not None:
            za, zb = self.band_zeta
            lines.append(
                f"  band: {self.band.angle_deg:g} deg, thickness asked {self.band.thickness:g} cm, "
                f"tagged {self.band_thickness_effective:.4f} cm normal to the band (layers "
                f"{self.band_layers[0]}..{self.band_layers[1] - 1}, zeta {za:.4f}-{zb:.4f}); "
                f"{self.n_band_cells} cells inside, {self.n_cells - self.n_band_cells} outside; "
                f"max vertical squeeze in the ramps {self.max_squeeze:.3f}"
            )
        if self.quality:
            q = self.quality
            lines.append(
                f"  quality: scaled Jacobian min {q['min_scaled_jacobian']:.4f} mean "
                f"{q['mean_scaled_jacobian']:.4f}; min det J (corners and Gauss points) "
                f"{q['min_det_jacobian']:.3e} cm^3, min det J / mean cell volume "
                f"{q['min_det_jacobian_rel']:.4f}"
            )
        return "\n".join(lines)


def plan_cylinder(
    diameter: float = 1.0,
    height: float = 2.3,
    h_xy: float = PAPER.h_xy,
    h_z: float = PAPER.h_z,
    band: BandSpec | None = None,
    *,
    core_ratio: float = 0.5,
    core_bulge: float = 0.15,
    n_core: int | None = None,
    n_radial: int | None = None,
    n_layers: int | None = None,
) -> CylinderInfo:
    """Element counts (and band layers) for the given sizes; pure Python, checks every input.

    ``n_core``, ``n_radial``, ``n_layers`` override the counts derived from ``h_xy``, ``h_z``.
    Raises ValueError for impossible input (odd ``n_core``, band outside the cylinder, band
    thinner than a layer, ramps too short for the inclination).
    """
    if not (diameter > 0 and height > 0):
        raise ValueError(f"diameter and height must be positive, got {diameter}, {height}")
    if not (h_xy > 0 and h_z > 0):
        raise ValueError(f"element sizes must be positive, got h_xy={h_xy}, h_z={h_z}")
    if not (0.1 <= core_ratio <= 0.65):
        raise ValueError(f"core_ratio (core half-side / radius) must be in [0.1, 0.65], got {core_ratio}")
    if not (0.0 <= core_bulge <= 0.3):
        raise ValueError(f"core_bulge must be in [0, 0.3], got {core_bulge}")
    r = 0.5 * diameter
    a = core_ratio * r
    if n_core is None:
        n_core = max(2, 2 * round((0.5 * math.pi * r + 2 * a) / (2 * h_xy) / 2))
    if n_radial is None:
        n_radial = max(1, round((r - 0.5 * a * (1 + math.sqrt(2))) / h_xy))
    if n_layers is None:
        n_layers = max(1, round(height / h_z))
    if n_core < 2 or n_core % 2:
        raise ValueError(f"n_core must be even and >= 2 (node lines on x = 0 and y = 0), got {n_core}")
    if n_radial < 1 or n_layers < 1:
        raise ValueError(f"n_radial and n_layers must be >= 1, got {n_radial}, {n_layers}")
    info = CylinderInfo(diameter, height, a, int(n_core), int(n_radial), int(n_layers),
                        core_bulge=float(core_bulge))
    if band is None:
        return info

    if not (-80.0 < band.angle_deg < 80.0):
        raise ValueError(f"band angle must be within (-80, 80) degrees, got {band.angle_deg}")
    if not band.thickness > 0:
        raise ValueError(f"band thickness must be positive, got {band.thickness}")
    zc = 0.5 * height if band.z_centre is None else float(band.z_centre)
    band = replace(band, z_centre=zc)
    dz = height / n_layers
    half = 0.5 * band.thickness / band.cos  # vertical half-thickness in reference coordinates
    mids = (np.arange(n_layers) + 0.5) * dz
    inside = np.flatnonzero(np.abs(mids - zc) < half)
    if inside.size == 0:
        raise ValueError(
            f"band of thickness {band.thickness} cm holds no whole layer of height {dz:.4g} cm "
            f"(a layer is inside when its mid-height is within {half:.4g} cm of z_centre {zc}); "
            "make the band thicker or h_z smaller"
        )
    i0, i1 = int(inside[0]), int(inside[-1]) + 1
    if i0 < 1 or i1 > n_layers - 1:
        raise ValueError(
            f"band layers {i0}..{i1 - 1} of {n_layers} leave no layer to grade back to the flat "
            "bottom/top; move z_centre or make the band thinner"
        )
    info.band, info.band_layers = band, (i0, i1)
    if info.max_squeeze >= MAX_SQUEEZE:
        raise ValueError(
            f"a band at {band.angle_deg} deg rises tan(theta) R = {abs(band.tan) * r:.4g} cm across "
            f"the radius but only {min(i0 * dz, height - i1 * dz):.4g} cm of layers separate it from "
            f"the bottom/top: vertical squeeze {info.max_squeeze:.3f} >= {MAX_SQUEEZE} (cells "
            "would degenerate); make the band thinner or the angle smaller"
        )
    return info


def band_weight(zeta: np.ndarray, info: CylinderInfo) -> np.ndarray:
    """w(ζ): 1 on the band layers, linear to 0 at ζ = 0 and ζ = H (0 everywhere without band)."""
    zeta = np.asarray(zeta, dtype=float)
    if info.band_zeta is None:
        return np.zeros_like(zeta)
    za, zb = info.band_zeta
    return np.interp(zeta, [0.0, za, zb, info.height], [0.0, 1.0, 1.0, 0.0])


def band_map(x: np.ndarray, zeta: np.ndarray, info: CylinderInfo) -> np.ndarray:
    """Physical height z of reference points (x, ·, ζ): z = ζ + w(ζ) tan(θ) x."""
    if info.band is None:
        return np.asarray(zeta, dtype=float).copy()
    return np.asarray(zeta, float) + band_weight(zeta, info) * info.band.tan * np.asarray(x, float)


# --------------------------------------------------------------------------------------------
# Quality of linear hexahedra
# --------------------------------------------------------------------------------------------

# gmsh hexahedron vertex order -> tensor-product order (vertex (i, j, k) at i + 2 j + 4 k),
# which is the dolfinx geometry order.
GMSH_TO_TP = np.array([0, 1, 3, 2, 4, 5, 7, 6])


def _dshape(xi: np.ndarray) -> np.ndarray:
    """Derivatives of the 8 trilinear shape functions at points xi (m, 3) in [0, 1]^3: (m, 8, 3)."""
    m = xi.shape[0]
    d = np.empty((m, 8, 3))
    for v in range(8):
        c = np.array([v & 1, (v >> 1) & 1, (v >> 2) & 1])
        f = np.where(c == 1, xi, 1 - xi)  # (m, 3) 1-D factors
        s = np.where(c == 1, 1.0, -1.0)
        d[:, v, 0] = s[0] * f[:, 1] * f[:, 2]
        d[:, v, 1] = s[1] * f[:, 0] * f[:, 2]
        d[:, v, 2] = s[2] * f[:, 0] * f[:, 1]
    return d


def hex_quality(x: np.ndarray, cells: np.ndarray) -> dict[str, np.ndarray]:
    """Per-cell quality of linear hexahedra with vertices in tensor-product order.

    x: (n, 3) coordinates; cells: (c, 8) vertex indices, vertex (i, j, k) at i + 2 j + 4 k.
    Returns per-cell arrays: ``scaled_jacobian`` (min over the 8 corners of the determinant of
    the 3 unit edge vectors: 1 for a box, cos(θ) for a box sheared by θ, <= 0 when inverted),
    ``det_jacobian`` (min of det dx/dξ on ξ ∈ [0, 1]^3 over the 8 corners and the 8 Gauss
    points; the corner value equals the determinant of the edge vectors) and ``volume``
    (2x2x2 Gauss rule, exact for trilinear hexahedra).
    """
    xc = np.asarray(x, float)[np.asarray(cells)]  # (c, 8, 3)
    corners = np.array([[v & 1, (v >> 1) & 1, (v >> 2) & 1] for v in range(8)], float)
    g = 0.5 + np.array([-1, 1]) / (2 * math.sqrt(3))
    gauss = np.array([[g[i], g[j], g[k]] for k in range(2) for j in range(2) for i in range(2)])
    jc = np.einsum("cvd,pve->cpde", xc, _dshape(corners))  # (c, 8, 3, 3): J[d, e] = dx_d/dξ_e
    jg = np.einsum("cvd,pve->cpde", xc, _dshape(gauss))
    detc, detg = np.linalg.det(jc), np.linalg.det(jg)
    lengths = np.linalg.norm(jc, axis=2)  # (c, 8, 3) edge lengths (columns)
    sj = detc / np.prod(lengths, axis=2)
    return {
        "scaled_jacobian": sj.min(axis=1),
        "det_jacobian": np.minimum(detc.min(axis=1), detg.min(axis=1)),
        "volume": detg.sum(axis=1) / 8.0,
    }


def _quality_summary(q: dict[str, np.ndarray]) -> dict[str, float]:
    mean_vol = float(q["volume"].mean())
    return {
        "min_scaled_jacobian": float(q["scaled_jacobian"].min()),
        "mean_scaled_jacobian": float(q["scaled_jacobian"].mean()),
        "min_det_jacobian": float(q["det_jacobian"].min()),
        "min_det_jacobian_rel": float(q["det_jacobian"].min() / mean_vol),
        "volume": float(q["volume"].sum()),
    }


# --------------------------------------------------------------------------------------------
# gmsh model
# --------------------------------------------------------------------------------------------


def cylinder_model(
    diameter: float = 1.0,
    height: float = 2.3,
    h_xy: float = PAPER.h_xy,
    h_z: float = PAPER.h_z,
    band: BandSpec | None = None,
    **counts: Any,
) -> CylinderInfo:
    """Build and mesh the O-grid cylinder in the current gmsh model (gmsh must be initialised).

    Keyword ``counts``: ``core_ratio``, ``core_bulge``, ``n_core``, ``n_radial``, ``n_layers`` (see
    :func:`plan_cylinder`). Adds physical groups: volumes 1 (``cylinder``, or ``outside``) and
    2 (``band``), surfaces 1 ``bottom``, 2 ``top``, 3 ``lateral``. With a band, moves the nodes
    by :func:`band_map`. Returns the :class:`CylinderInfo` with the quality of the mesh.
    """
    import gmsh

    info = plan_cylinder(diameter, height, h_xy, h_z, band, **counts)
    r, a, nc, nr = info.radius, info.core_half, info.n_core, info.n_radial
    geo = gmsh.model.geo

    centre = geo.addPoint(0, 0, 0)
    core_pts, rim_pts = [], []
    for k in range(4):  # corners on the diagonals, counter-clockwise from the first quadrant
        ang = 0.25 * math.pi + 0.5 * math.pi * k
        core_pts.append(geo.addPoint(a * math.sqrt(2) * math.cos(ang), a * math.sqrt(2) * math.sin(ang), 0))
        rim_pts.append(geo.addPoint(r * math.cos(ang), r * math.sin(ang), 0))
    if info.core_bulge == 0:
        sides = [geo.addLine(core_pts[k], core_pts[(k + 1) % 4]) for k in range(4)]
    else:  # circular arcs through the corners whose midpoints sit at a (1 + bulge) on the axes
        m = a * (1 + info.core_bulge)
        d = (2 * a * a - m * m) / (2 * (m - a))  # the arc centre is at -d along the axis
        sides = []
        for k in range(4):
            ang = 0.5 * math.pi * (k + 1)
            ctr = geo.addPoint(-d * math.cos(ang), -d * math.sin(ang), 0)
            sides.append(geo.addCircleArc(core_pts[k], ctr, core_pts[(k + 1) % 4]))
    spokes = [geo.addLine(core_pts[k], rim_pts[k]) for k in range(4)]
    arcs = [geo.addCircleArc(rim_pts[k], centre, rim_pts[(k + 1) % 4]) for k in range(4)]
    for c in sides + arcs:
        geo.mesh.setTransfiniteCurve(c, nc + 1)
    for c in spokes:
        geo.mesh.setTransfiniteCurve(c, nr + 1)
    surfaces = [geo.addPlaneSurface([geo.addCurveLoop(sides)])]
    for k in range(4):
        loop = geo.addCurveLoop([sides[k], spokes[(k + 1) % 4], -arcs[k], -spokes[k]])
        surfaces.append(geo.addPlaneSurface([loop]))
    for s in surfaces:
        geo.mesh.setTransfiniteSurface(s)
        geo.mesh.setRecombine(2, s)

    # Extrude in stages so that the band layers form their own volumes.
    if info.band_layers is None:
        stages = [(info.n_layers, OUTSIDE)]
    else:
        i0, i1 = info.band_layers
        stages = [(i0, OUTSIDE), (i1 - i0, BAND), (info.n_layers - i1, OUTSIDE)]
    volumes: dict[int, list[int]] = {OUTSIDE: [], BAND: []}
    base = [(2, s) for s in surfaces]
    for n, tag in stages:
        out = geo.extrude(base, 0, 0, n * info.dz, numElements=[n], recombine=True)
        # out: for each input surface, (2, top), (3, volume), then its lateral surfaces
        tops = [out[i - 1] for i, e in enumerate(out) if e[0] == 3]
        volumes[tag] += [e[1] for e in out if e[0] == 3]
        base = tops
    geo.synchronize()
    gmsh.model.mesh.generate(3)
    # Arc centres are points of the model that no curve starts or ends at; their nodes belong
    # to no cell and dolfinx cannot build a mesh with such nodes. Drop them and renumber.
    orphans = [e for e in gmsh.model.getEntities(0) if not gmsh.model.getAdjacencies(*e)[0].size]
    gmsh.model.mesh.clear(orphans)
    gmsh.model.mesh.renumberNodes()

    # Classify boundary surfaces by their nodes (reference coordinates, before the band map).
    facets: dict[int, list[int]] = {BOTTOM: [], TOP: [], LATERAL: []}
    tol = 1e-9 * max(diameter, height)
    for _, s in gmsh.model.getEntities(2):
        _, xyz, _ = gmsh.model.mesh.getNodes(2, s, includeBoundary=True)
        xyz = xyz.reshape(-1, 3)
        if np.all(np.abs(xyz[:, 2]) < tol):
            facets[BOTTOM].append(s)
        elif np.all(np.abs(xyz[:, 2] - height) < tol):
            facets[TOP].append(s)
        elif np.all(np.abs(np.hypot(xyz[:, 0], xyz[:, 1]) - r) < tol):
            facets[LATERAL].append(s)
    if info.band is None:
        gmsh.model.setPhysicalName(3, gmsh.model.addPhysicalGroup(3, volumes[OUTSIDE], OUTSIDE), "cylinder")
    else:
        gmsh.model.setPhysicalName(3, gmsh.model.addPhysicalGroup(3, volumes[OUTSIDE], OUTSIDE), "outside")
        gmsh.model.setPhysicalName(3, gmsh.model.addPhysicalGroup(3, volumes[BAND], BAND), "band")
    for tag, name in ((BOTTOM, "bottom"), (TOP, "top"), (LATERAL, "lateral")):
        gmsh.model.setPhysicalName(2, gmsh.model.addPhysicalGroup(2, facets[tag], tag), name)

    # gmsh places the nodes of the arcs to about 1e-9: snap the nodes that belong on the
    # planes x = 0, y = 0, z = 0, z = H and on the circle exactly there, then apply the band map.
    node_tags, xyz, _ = gmsh.model.mesh.getNodes()
    xyz = xyz.reshape(-1, 3)
    snap = 1e-6 * min(r, info.dz)
    xyz[np.abs(xyz) < snap] = 0.0
    xyz[np.abs(xyz[:, 2] - height) < snap, 2] = height
    rad = np.hypot(xyz[:, 0], xyz[:, 1])
    rim = np.abs(rad - r) < snap
    xyz[rim, :2] *= (r / rad[rim])[:, None]
    xyz[:, 2] = band_map(xyz[:, 0], xyz[:, 2], info)
    for t, p in zip(node_tags, xyz):
        gmsh.model.mesh.setNode(int(t), p.tolist(), [])

    if len(node_tags) != info.n_nodes:
        raise MeshError(f"gmsh produced {len(node_tags)} nodes, expected {info.n_nodes}")
    etypes, _, enodes = gmsh.model.mesh.getElements(3)
    if list(etypes) != [5]:
        raise MeshError(f"expected only 8-node hexahedra (gmsh type 5), got element types {list(etypes)}")
    index = np.zeros(int(node_tags.max()) + 1, dtype=np.int64)
    index[node_tags.astype(np.int64)] = np.arange(len(node_tags))
    cells = index[enodes[0].astype(np.int64)].reshape(-1, 8)[:, GMSH_TO_TP]
    if cells.shape[0] != info.n_cells:
        raise MeshError(f"gmsh produced {cells.shape[0]} hexahedra, expected {info.n_cells}")
    info.quality = _quality_summary(hex_quality(xyz, cells))
    if info.quality["min_det_jacobian"] <= 0:
        raise MeshError(f"inverted hexahedra (min det J = {info.quality['min_det_jacobian']:.3e})")
    return info


@contextlib.contextmanager
def gmsh_session(name: str = "cylinder"):
    """A fresh gmsh model; initialises gmsh if needed and restores the previous state after."""
    import gmsh

    own = not gmsh.isInitialized()
    if own:
        gmsh.initialize(interruptible=False)
    previous = None if own else gmsh.model.getCurrent()
    verbosity = gmsh.option.getNumber("General.Verbosity")
    gmsh.option.setNumber("General.Verbosity", 2)  # errors and warnings only
    gmsh.model.add(name)
    try:
        yield gmsh
    finally:
        if own:
            gmsh.finalize()
        else:
            gmsh.model.remove()
            gmsh.option.setNumber("General.Verbosity", verbosity)
            if previous:
                with contextlib.suppress(Exception):
                    gmsh.model.setCurrent(previous)


def _name_tags(cell_tags, facet_tags) -> None:
    if cell_tags is not None:
        cell_tags.name = "cell_tags"
    if facet_tags is not None:
        facet_tags.name = "facet_tags"


def create_cylinder(
    comm,
    diameter: float = 1.0,
    height: float = 2.3,
    h_xy: float = PAPER.h_xy,
    h_z: float = PAPER.h_z,
    band: BandSpec | None = None,
    *,
    rank: int = 0,
    partitioner=None,
    **counts: Any,
):
    """dolfinx mesh of the O-grid cylinder: ``(mesh, cell_tags, facet_tags)``. Collective on comm.

    Only ``rank`` builds the gmsh model; the mesh is then distributed by dolfinx. Arguments as
    :func:`cylinder_model`. Input errors raise ValueError on every rank; a gmsh failure on the
    building rank raises MeshError on every rank (no rank is left waiting).
    """
    import dolfinx_solver  # noqa: F401  (must precede dolfinx)
    from dolfinx.io import gmsh as dgmsh

    plan_cylinder(diameter, height, h_xy, h_z, band, **counts)  # same ValueError on all ranks
    with contextlib.ExitStack() as stack:
        error = None
        if comm.rank == rank:
            try:
                gmsh = stack.enter_context(gmsh_session())
                cylinder_model(diameter, height, h_xy, h_z, band, **counts)
            except Exception as exc:  # reported on every rank below
                error = f"{type(exc).__name__}: {exc}"
        error = comm.bcast(error, root=rank)
        if error is not None:
            raise MeshError(f"building the cylinder on rank {rank} failed: {error}")
        import gmsh

        data = dgmsh.model_to_mesh(gmsh.model, comm, rank, gdim=3, partitioner=partitioner)
    _name_tags(data.cell_tags, data.facet_tags)
    return data.mesh, data.cell_tags, data.facet_tags


def write_msh(
    path: str | Path,
    diameter: float = 1.0,
    height: float = 2.3,
    h_xy: float = PAPER.h_xy,
    h_z: float = PAPER.h_z,
    band: BandSpec | None = None,
    **counts: Any,
) -> CylinderInfo:
    """Write the cylinder as a gmsh .msh file (format 4.1) and return its CylinderInfo.

    Runs in the calling process only (call it on one rank).
    """
    path = Path(path)
    if path.suffix != ".msh":
        raise ValueError(f"{path}: write_msh writes .msh files (use write_xdmf for XDMF)")
    path.parent.mkdir(parents=True, exist_ok=True)
    with gmsh_session() as gmsh:
        info = cylinder_model(diameter, height, h_xy, h_z, band, **counts)
        gmsh.option.setNumber("Mesh.MshFileVersion", 4.1)
        gmsh.write(str(path))
    return info


def write_xdmf(path: str | Path, mesh, cell_tags=None, facet_tags=None) -> None:
    """Write mesh and tags to XDMF/HDF5 as grids ``mesh``, ``cell_tags``, ``facet_tags``. Collective."""
    import dolfinx_solver  # noqa: F401
    from dolfinx.io import XDMFFile

    path = Path(path)
    if path.suffix != ".xdmf":
        raise ValueError(f"{path}: write_xdmf writes .xdmf files")
    if mesh.comm.rank == 0:
        path.parent.mkdir(parents=True, exist_ok=True)
    mesh.comm.barrier()
    tdim = mesh.topology.dim
    mesh.topology.create_connectivity(tdim - 1, tdim)
    mesh.name = "mesh"
    with XDMFFile(mesh.comm, str(path), "w") as f:
        f.write_mesh(mesh)
        for tags, name in ((cell_tags, "cell_tags"), (facet_tags, "facet_tags")):
            if tags is not None:
                tags.name = name
                f.write_meshtags(tags, mesh.geometry)


def _xdmf_grids(path: Path) -> tuple[set[str], list[Path]]:
    """Grid names and HDF5 files referenced by an XDMF file (plain XML, read on every rank)."""
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise MeshError(f"{path}: not a readable XDMF file ({exc})") from None
    names = {g.get("Name", "") for g in root.iter("Grid")}
    h5 = set()
    for item in root.iter("DataItem"):
        if item.get("Format") == "HDF" and item.text and ":" in item.text:
            h5.add(path.parent / item.text.strip().split(":")[0])
    return names, sorted(h5)


def _check_tags(path, mesh, tags, kind: str, required: tuple[int, ...] | None) -> None:
    """Collective: raise MeshError on every rank if tags are missing."""
    from mpi4py import MPI

    comm = mesh.comm
    values = np.array([], dtype=np.int32) if tags is None else tags.values
    present = comm.allreduce(0 if tags is None else 1, op=MPI.MAX)
    if not present:
        raise MeshError(f"{path}: no {kind} tags (physical groups of dimension "
                        f"{mesh.topology.dim - (kind == 'facet')}) in the file")
    if required:
        counts = np.array([np.count_nonzero(values == v) for v in required], dtype=np.int64)
        total = np.zeros_like(counts)
        comm.Allreduce(counts, total, op=MPI.SUM)
        missing = [v for v, n in zip(required, total) if n == 0]
        if missing:
            raise MeshError(f"{path}: {kind} tags {missing} are missing (expected {list(required)})")


def load_mesh(
    path: str | Path,
    comm,
    *,
    rank: int = 0,
    require_cell_tags: tuple[int, ...] | None = (),
    require_facet_tags: tuple[int, ...] | None = (BOTTOM, TOP, LATERAL),
    partitioner=None,
):
    """Read ``(mesh, cell_tags, facet_tags)`` from a gmsh .msh or a dolfinx XDMF file. Collective.

    ``require_*_tags``: tag values that must occur (``()``: the tags must exist, any values;
    ``None``: tags are optional and may come back None). Raises FileNotFoundError for a missing
    file, MeshError for an unreadable file or missing tags, on every rank alike.
    """
    import dolfinx_solver  # noqa: F401
    from dolfinx.io import XDMFFile
    from dolfinx.io import gmsh as dgmsh

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"mesh file {path} does not exist")
    suffix = path.suffix.lower()
    if suffix == ".msh":
        with contextlib.ExitStack() as stack:
            error = None
            if comm.rank == rank:
                try:
                    gmsh = stack.enter_context(gmsh_session("read"))
                    gmsh.merge(str(path))
                    if not gmsh.model.getPhysicalGroups(3):
                        raise MeshError("no physical group of dimension 3 (cells) in the file")
                except Exception as exc:
                    error = f"{type(exc).__name__}: {exc}"
            error = comm.bcast(error, root=rank)
            if error is not None:
                raise MeshError(f"{path}: cannot read the gmsh file: {error}")
            import gmsh

            data = dgmsh.model_to_mesh(gmsh.model, comm, rank, gdim=3, partitioner=partitioner)
        mesh, cell_tags, facet_tags = data.mesh, data.cell_tags, data.facet_tags
    elif suffix == ".xdmf":
        names, h5 = _xdmf_grids(path)
        for f in h5:
            if not f.is_file():
                raise FileNotFoundError(f"{path}: its data file {f} does not exist")
        if "mesh" not in names:
            raise MeshError(f"{path}: no grid named 'mesh' (grids: {sorted(names)}); write it "
                            "with meshes.cylinder.write_xdmf")
        for name, req in (("cell_tags", require_cell_tags), ("facet_tags", require_facet_tags)):
            if req is not None and name not in names:
                raise MeshError(f"{path}: no grid named {name!r} (grids: {sorted(names)})")
        with XDMFFile(comm, str(path), "r") as f:
            mesh = f.read_mesh(name="mesh")
            tdim = mesh.topology.dim
            mesh.topology.create_connectivity(tdim - 1, tdim)
            cell_tags = f.read_meshtags(mesh, name="cell_tags") if "cell_tags" in names else None
            facet_tags = f.read_meshtags(mesh, name="facet_tags") if "facet_tags" in names else None
    else:
        raise MeshError(f"{path}: unknown mesh format {path.suffix!r} (expected .msh or .xdmf)")
    if require_cell_tags is not None:
        _check_tags(path, mesh, cell_tags, "cell", require_cell_tags)
    if require_facet_tags is not None:
        _check_tags(path, mesh, facet_tags, "facet", require_facet_tags)
    _name_tags(cell_tags, facet_tags)
    return mesh, cell_tags, facet_tags


# --------------------------------------------------------------------------------------------
# CLI
# --------------------------------------------------------------------------------------------


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m meshes.cylinder",
        description="All-hexahedral O-grid cylinder of paper §4.1/§4.2 (optionally with a band "
        "of layers inclined at 48°). Writes .msh (gmsh) or .xdmf (dolfinx; works under mpiexec).",
    )
    p.add_argument("--out", required=True, help="output file, .msh or .xdmf")
    p.add_argument("--preset", choices=["paper", "coarse"], default="paper",
                   help="target sizes: paper h_xy=0.15 h_z=0.14 (default), coarse h_xy=0.2 h_z=0.3")
    p.add_argument("--h-xy", type=float, help="in-plane element size, cm (overrides the preset)")
    p.add_argument("--h-z", type=float, help="layer height, cm (overrides the preset)")
    p.add_argument("--diameter", type=float, default=1.0, help="cm (default 1.0)")
    p.add_argument("--height", type=float, default=2.3, help="cm (default 2.3)")
    p.add_argument("--core-ratio", type=float, default=0.5, help="core half-side / radius (0.5)")
    p.add_argument("--core-bulge", type=float, default=0.15,
                   help="outward bulge of the core sides at their midpoints, fraction of a (0.15)")
    p.add_argument("--band", action="store_true", help="inclined band of layers (paper §4.2.1)")
    p.add_argument("--band-angle", type=float, default=48.0, help="degrees to the horizontal (48)")
    p.add_argument("--band-thickness", type=float, default=0.4, help="normal to the band, cm (0.4)")
    p.add_argument("--band-centre", type=float, default=None, help="z of the band on the axis (H/2)")
    args = p.parse_args(argv)

    size = {"paper": PAPER, "coarse": COARSE}[args.preset]
    h_xy = args.h_xy if args.h_xy is not None else size.h_xy
    h_z = args.h_z if args.h_z is not None else size.h_z
    band = BandSpec(args.band_angle, args.band_thickness, args.band_centre) if args.band else None
    kw = dict(diameter=args.diameter, height=args.height, h_xy=h_xy, h_z=h_z, band=band,
              core_ratio=args.core_ratio, core_bulge=args.core_bulge)
    out = Path(args.out)
    try:
        if out.suffix == ".msh":
            from mpi4py import MPI

            if MPI.COMM_WORLD.rank == 0:
                info = write_msh(out, **kw)
                print(info.summary())
                print(f"wrote {out}")
        elif out.suffix == ".xdmf":
            from mpi4py import MPI

            comm = MPI.COMM_WORLD
            if comm.rank == 0:
                with gmsh_session():
                    info = cylinder_model(**kw)  # for the summary and the quality
            mesh, ct, ft = create_cylinder(comm, **kw)
            write_xdmf(out, mesh, ct, ft)
            if comm.rank == 0:
                print(info.summary())
                print(f"wrote {out} (and {out.with_suffix('.h5')})")
        else:
            p.error(f"--out must end in .msh or .xdmf, got {out}")
    except (ValueError, MeshError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
