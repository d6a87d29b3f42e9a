"""The hard part library (issue 14): filleted polygons at the limits of the 2.5 mm sensor tip.

Kept apart from the seven built-ins (fitting.library.BUILTIN_SPECS) so that their published figures
do not move. Every part is a `polygon` with one fillet radius per vertex (exact lines and arcs):
V-notches of 30-60 degrees with concave fillets of 3-4 mm at the bottom and 0.5-1 mm convex corners at
the mouth, a slot 1 mm wider than the tip, concave fillets of 3 mm, sharp convex corners, small parts,
long straight edges, a part near the Cobra 600's reach, and a dovetail whose mouth is narrower than
the tip (the stick physically cannot enter it: `fitting.reach` says which stretch).

`random_hard_spec(seed)` draws more of the same kind, deterministically per seed, for the benchmark.
`approach_for(part)` gives the start 25 mm out and the straight-in heading the benchmark uses.
Points go counter-clockwise; builders work on vertices and return JSON specs.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from fitting.parts import Part, PartError, part_from_json
from fitting.workspace import COBRA_600

Spec = dict[str, Any]
Vertex = tuple[float, float, float]  # x, y, fillet radius


def _edge_frame(a: Vertex, b: Vertex) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Midpoint, unit direction and inward normal (left of a counter-clockwise edge), length."""
    pa, pb = np.array(a[:2]), np.array(b[:2])
    length = float(np.linalg.norm(pb - pa))
    d = (pb - pa) / length
    return 0.5 * (pa + pb), d, np.array([-d[1], d[0]]), length


def v_notch(a: Vertex, b: Vertex, angle_deg: float, depth_mm: float, bottom_mm: float, mouth_mm: float,
            at: float = 0.5) -> list[Vertex]:
    """The vertices that cut a V-notch of `angle_deg` (full opening) into edge a -> b (a and b excluded)."""
    m, d, inward, length = _edge_frame(a, b)
    m = np.array(a[:2]) + at * length * d
    half = depth_mm * math.tan(math.radians(angle_deg) / 2)
    p1, q, p2 = m - half * d, m + depth_mm * inward, m + half * d
    return [(float(p1[0]), float(p1[1]), mouth_mm), (float(q[0]), float(q[1]), bottom_mm),
            (float(p2[0]), float(p2[1]), mouth_mm)]


def slot(a: Vertex, b: Vertex, width_mm: float, depth_mm: float, bottom_mm: float, mouth_mm: float,
         flare_mm: float = 0.0, at: float = 0.5) -> list[Vertex]:
    """A slot of `width_mm` at the mouth, `width_mm + 2 flare_mm` at the bottom (a dovetail if > 0)."""
    m, d, inward, length = _edge_frame(a, b)
    m = np.array(a[:2]) + at * length * d
    w, f = 0.5 * width_mm, flare_mm
    pts = [m - w * d, m - (w + f) * d + depth_mm * inward, m + (w + f) * d + depth_mm * inward, m + w * d]
    radii = [mouth_mm, bottom_mm, bottom_mm, mouth_mm]
    return [(float(p[0]), float(p[1]), r) for p, r in zip(pts, radii, strict=True)]


def polygon_spec(name: str, vertices: list[Vertex], description: str) -> Spec:
    return {
        "name": name,
        "kind": "polygon",
        "points_mm": [[round(x, 4), round(y, 4)] for x, y, _ in vertices],
        "fillet_mm": [round(r, 4) for _, _, r in vertices],
        "description": description,
    }


def rectangle(cx: float, cy: float, w: float, h: float, r: float) -> list[Vertex]:
    return [(cx - w / 2, cy - h / 2, r), (cx + w / 2, cy - h / 2, r), (cx + w / 2, cy + h / 2, r),
            (cx - w / 2, cy + h / 2, r)]


def regular(cx: float, cy: float, radius: float, n: int, r: float, phase_deg: float = 0.0) -> list[Vertex]:
    a0 = math.radians(phase_deg)
    return [(cx + radius * math.cos(a0 + 2 * math.pi * k / n), cy + radius * math.sin(a0 + 2 * math.pi * k / n), r)
            for k in range(n)]


def rotated(vertices: list[Vertex], deg: float, about: tuple[float, float]) -> list[Vertex]:
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    ox, oy = about
    return [(ox + c * (x - ox) - s * (y - oy), oy + s * (x - ox) + c * (y - oy), r) for x, y, r in vertices]


def _notched(base: list[Vertex], edge: int, cut: list[Vertex]) -> list[Vertex]:
    return base[: edge + 1] + cut + base[edge + 1 :]


def _cross(cx: float, cy: float, span: float, arm: float, convex: float, concave: float) -> list[Vertex]:
    s, a = span / 2, arm / 2
    quarter = [(s, -a, convex), (s, a, convex), (a, a, concave)]
    out: list[Vertex] = []
    for k in range(4):  # the same quarter turned by 90 degrees each time
        c, sn = [(1, 0), (0, 1), (-1, 0), (0, -1)][k]
        out += [(cx + c * x - sn * y, cy + sn * x + c * y, r) for x, y, r in quarter]
    return out


def _hard_specs() -> list[Spec]:
    box = rectangle(380.0, 0.0, 80.0, 60.0, 3.0)  # top edge is 2 -> 3 (right to left)
    pent = regular(380.0, 0.0, 36.0, 5, 2.0, phase_deg=-90.0)
    hexa = regular(380.0, 0.0, 35.0, 6, 2.5, phase_deg=0.0)
    slab = rectangle(380.0, 0.0, 90.0, 50.0, 4.0)  # right edge is 1 -> 2
    return [
        polygon_spec("notch-v30", _notched(box, 2, v_notch(box[2], box[3], 30.0, 16.0, 3.0, 0.8)),
                     "80 x 60 mm block, a 30-degree V-notch 16 mm deep in the top: 3 mm at its bottom, "
                     "0.8 mm corners at its mouth"),
        polygon_spec("notch-v45", _notched(pent, 1, v_notch(pent[1], pent[2], 45.0, 12.0, 3.5, 0.5, at=0.4)),
                     "pentagon, a 45-degree V-notch 12 mm deep: 3.5 mm bottom, 0.5 mm mouth corners"),
        polygon_spec("notch-v60", _notched(hexa, 3, v_notch(hexa[3], hexa[4], 60.0, 10.0, 4.0, 1.0)),
                     "hexagon, a 60-degree V-notch 10 mm deep: 4 mm bottom, 1 mm mouth corners"),
        polygon_spec("slot-6mm", _notched(slab, 1, slot(slab[1], slab[2], 6.0, 14.0, 2.9, 0.8)),
                     "90 x 50 mm slab, a slot 6 mm wide (the tip is 5 mm) and 14 mm deep in its right side"),
        polygon_spec("cross-3mm", _cross(380.0, 0.0, 70.0, 24.0, 1.0, 3.0),
                     "a plus-shaped part: four concave 3 mm fillets, eight 1 mm convex corners"),
        polygon_spec("square-sharp", rotated(rectangle(380.0, 0.0, 50.0, 50.0, 0.5), 15.0, (380.0, 0.0)),
                     "50 mm square turned 15 degrees, 0.5 mm corners"),
        {"name": "disc-8mm", "kind": "circle", "center_mm": [380.0, 0.0], "radius_mm": 8.0,
         "description": "a 16 mm disc: the path round it has a 10.5 mm radius"},
        polygon_spec("hex-small", regular(380.0, 0.0, 12.0, 6, 1.0, phase_deg=10.0),
                     "a hexagon 24 mm across its corners, 1 mm fillets"),
        polygon_spec("bar-long", rectangle(380.0, 0.0, 200.0, 24.0, 1.5),
                     "200 x 24 mm bar: long straight edges, 1.5 mm corners"),
        polygon_spec("edge-reach", [(520.0, -40.0, 3.0), (584.0, -25.0, 2.0), (584.0, 25.0, 2.0), (520.0, 40.0, 3.0)],
                     "a trapezoid whose outer edge is 584-585 mm from the base, near the Cobra 600's 600 mm reach"),
        polygon_spec("dovetail", _notched(slab, 1, slot(slab[1], slab[2], 4.0, 10.0, 2.8, 0.5, flare_mm=3.0)),
                     "a dovetail slot whose mouth (4 mm) is narrower than the tip (5 mm): the stick cannot "
                     "enter it, and the tracker can only bridge it"),
    ]


HARD_SPECS: list[Spec] = _hard_specs()
# parts the tip cannot trace all of: their reports carry the stretch it cannot reach (fitting.reach)
NOT_TRACEABLE = frozenset({"dovetail"})


def random_hard_spec(seed: int, *, attempts: int = 100) -> Spec:
    """A random filleted polygon with a notch or a slot, deterministic per seed.

    A jittered 4-7-gon 24-80 mm across, centred near (380, 0) and turned at random; one edge gets a
    V-notch of 30-60 degrees (bottom fillet 3-4 mm) or a slot 5.6-8 mm wide; convex corners 0.5-2 mm."""
    rng = np.random.default_rng(np.random.SeedSequence([14, seed]))
    for _ in range(attempts):
        n = int(rng.integers(4, 8))
        radius = float(rng.uniform(12.0, 40.0))
        cx, cy = 380.0 + rng.uniform(-30, 30), rng.uniform(-30, 30)
        angles = np.sort(rng.uniform(0, 2 * np.pi) + 2 * np.pi * (np.arange(n) + rng.uniform(-0.2, 0.2, n)) / n)
        radii = radius * rng.uniform(0.85, 1.15, n)
        base = [(cx + r * math.cos(a), cy + r * math.sin(a), float(rng.uniform(0.5, 2.0)))
                for r, a in zip(radii, angles, strict=True)]
        edge = int(np.argmax([math.dist(base[i][:2], base[(i + 1) % n][:2]) for i in range(n)]))
        a, b = base[edge], base[(edge + 1) % n]
        mouth = float(rng.uniform(0.5, 1.0))
        if rng.random() < 0.6:
            cut = v_notch(a, b, float(rng.uniform(30, 60)), float(rng.uniform(0.25, 0.45) * radius),
                          float(rng.uniform(3.0, 4.0)), mouth)
            kind = "V-notch"
        else:
            cut = slot(a, b, float(rng.uniform(5.6, 8.0)), float(rng.uniform(0.2, 0.4) * radius), 2.75, mouth)
            kind = "slot"
        spec = polygon_spec(f"random-{seed}", _notched(base, edge, cut), f"random {n}-gon with a {kind} (seed {seed})")
        try:
            part_from_json(spec)
        except PartError:
            continue
        return spec
    raise PartError(f"no valid random part in {attempts} draws for seed {seed}")


def approach_for(part: Part, distance_mm: float = 25.0, window_mm: float = 5.0) -> tuple[tuple[float, float], float]:
    """(start_mm, approach_deg): a start `distance_mm` out along the outward normal of the flattest
    stretch of the outline (least |curvature| within +-window_mm), heading straight in. The start must
    lie in the workspace with 10 mm to spare."""
    curve = part.curve
    s = np.linspace(0.0, curve.perimeter_mm, max(int(curve.perimeter_mm / 0.25), 64), endpoint=False)
    kappa = np.abs(curve.curvature(s))
    half = max(1, int(window_mm / (s[1] - s[0])))
    padded = np.concatenate([kappa[-half:], kappa, kappa[:half]])
    worst = np.array([padded[i : i + 2 * half + 1].max() for i in range(len(s))])
    starts = curve.point(s) + distance_mm * curve.outward_normal(s)
    inner, reach = COBRA_600.inner_mm + 10.0, COBRA_600.reach_mm - 10.0
    r = np.hypot(starts[:, 0], starts[:, 1])
    worst[(r < inner) | (r > reach)] = np.inf
    i = int(np.argmin(worst))  # the first of the flattest: deterministic
    n = curve.outward_normal(s[i : i + 1])[0]
    return (float(starts[i, 0]), float(starts[i, 1])), math.degrees(math.atan2(-n[1], -n[0]))
