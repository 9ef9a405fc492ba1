"""The four scenes of §6, built from a scenario: bodies, layout, attachments.

* falling (Fig 1, Fig 3; and the heterogeneous variant of §6.1): objects in
  grid layers, dropped onto the floor while converging on the scene's axis
  (or, with ``inward_y_share`` < 1, mostly on the plane x = 0), so
  collisions rise to dozens of pairs and the contact forces then push the
  objects apart again on the frictionless floor;
* bars (§6.2, Fig 4a): bars of soft blocks held by a wall at x = 0, the
  blocks of a bar tied by permanent interaction springs;
* independent (§6.3, Fig 5): objects far apart, each its own solver group.

All randomness (sizes order, jitter) comes from one generator seeded by the
scenario's ``seed``.
"""

from __future__ import annotations

import math
import os

import numpy as np

from simsched.errors import ConfigError
from simsched.physics.contact import attach_faces
from simsched.physics.integrator import EulerSettings
from simsched.physics.mesh import voxel_mesh
from simsched.physics.world import Attachment, Body, Physics, World
from simsched.scenario import BarsScene, FallingScene, IndependentScene, Scenario

#: Bytes the physics holds per particle, measured: the falling scene (FEM,
#: 3k-particle objects) peaks at 360 MB with 19,200 particles and 745 MB with
#: 57,600 (`simsched physics ... --scale 0.1 / 0.3`, peak RSS), ~10 kB each.
PHYSICS_BYTES_PER_PARTICLE = 10_000


def particles_at_most(scenario: Scenario) -> int:
    """An upper bound of the scene's particle count, from its keys alone."""
    scene = scenario.scene
    if isinstance(scene, BarsScene):
        return sum(scene.bar_blocks) * scenario.particles(scene.block_particles)
    return scene.objects * scenario.particles(scene.particles_max)


def check_fits(scenario: Scenario, memory_bytes: int | None = None) -> None:
    """ConfigError naming the scene when its physics cannot fit in this
    machine's memory (before minutes of building meshes, or a MemoryError)."""
    if memory_bytes is None:
        try:
            memory_bytes = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
        except (ValueError, OSError, AttributeError):  # not a POSIX system: no check
            return
    n = particles_at_most(scenario)
    need = n * PHYSICS_BYTES_PER_PARTICLE
    if need > memory_bytes:
        raise ConfigError(scenario.source, "scene", f"up to {n:,} particles need about "
                          f"{need / 2**30:,.0f} GiB for the physics, this machine has "
                          f"{memory_bytes / 2**30:,.0f} GiB (fewer or smaller objects, or "
                          "--scale)")


def build_world(scenario: Scenario) -> World:
    """The :class:`World` of a scenario, ready to step."""
    check_fits(scenario)
    rng = np.random.default_rng(scenario.seed)
    scene = scenario.scene
    if isinstance(scene, BarsScene):
        bodies, attachments = _bars(scenario, scene)
    else:
        bodies, attachments = _grid_objects(scenario, scene, rng), []
    return World(bodies, physics_of(scenario), attachments)


def physics_of(scenario: Scenario) -> Physics:
    """Scene-wide physics settings of a scenario."""
    s, t, w, c = scenario.solver, scenario.time, scenario.world, scenario.contact
    euler = EulerSettings(dt_s=t.dt_s, max_iterations=s.max_iterations, tolerance=s.tolerance,
                          small_denominator=s.small_denominator, warm_start=s.warm_start,
                          rayleigh_mass_per_s=s.rayleigh_mass_per_s,
                          rayleigh_stiffness_s=s.rayleigh_stiffness_s)
    return Physics(euler=euler, gravity_mps2=w.gravity_mps2,
                   floor_z_m=w.floor_z_m if w.floor else None,
                   contact_distance_m=c.distance_m, contact_stiffness_Npm3=c.stiffness_Npm3,
                   contacts=c.enabled, fem_method=scenario.material.fem_method)


def object_sizes(scenario: Scenario, lo: int, hi: int, n: int,
                 rng: np.random.Generator) -> np.ndarray:
    """(n,) particle counts spread geometrically over [lo, hi], shuffled, then scaled."""
    sizes = np.geomspace(lo, hi, n) if n > 1 else np.array([float(hi)])
    return np.array([scenario.particles(int(round(s))) for s in rng.permutation(sizes)])


def _shape_extent(shape: str, size_m: float, index: int) -> tuple[float, float, float]:
    if shape == "bar":  # a bar lies along x or y, alternately, so neighbours cross
        return (size_m, 0.5 * size_m, 0.5 * size_m) if index % 2 else \
               (0.5 * size_m, size_m, 0.5 * size_m)
    return (size_m, size_m, size_m)


def _grid_objects(scenario: Scenario, scene: FallingScene | IndependentScene,
                  rng: np.random.Generator) -> list[Body]:
    n = scene.objects
    sizes = object_sizes(scenario, scene.particles_min, scene.particles_max, n, rng)
    kinds = np.full(n, "fem", dtype=object)
    n_springs = int(round(scene.springs_fraction * n))
    kinds[rng.permutation(n)[:n_springs]] = "springs"
    layers = getattr(scene, "layers", 1)
    per_layer = math.ceil(n / layers)
    cols = math.ceil(math.sqrt(per_layer))
    rows = math.ceil(per_layer / cols)
    jitter = getattr(scene, "jitter_m", 0.0)
    inward = getattr(scene, "inward_speed_mps", 0.0)
    y_share = getattr(scene, "inward_y_share", 1.0)
    layer_pitch = scene.size_m + getattr(scene, "layer_gap_m", 0.0)
    r_max = max(math.hypot((cols - 1) / 2, (rows - 1) / 2) * scene.spacing_m, 1e-9)
    mat = scenario.material
    bodies = []
    for o in range(n):  # a loop over objects (tens), each meshed by a vectorised call
        layer, k = divmod(o, per_layer)
        r, c = divmod(k, cols)
        centre = np.array([(c - (cols - 1) / 2) * scene.spacing_m,
                           (r - (rows - 1) / 2) * scene.spacing_m, 0.0])
        centre[:2] += rng.uniform(-jitter, jitter, 2)
        shape = scene.shapes[o % len(scene.shapes)]
        extent = np.array(_shape_extent(shape, scene.size_m, o))
        origin = centre - extent / 2
        origin[2] = scenario.world.floor_z_m + scene.height_m + layer * layer_pitch
        mesh = voxel_mesh(shape, int(sizes[o]), tuple(extent), tuple(origin))
        velocity = (-inward * centre[0] / r_max, -inward * y_share * centre[1] / r_max, 0.0)
        bodies.append(Body(kind=str(kinds[o]), mesh=mesh, young_Pa=mat.young_Pa,
                           poisson=mat.poisson, density_kgpm3=mat.density_kgpm3,
                           velocity_mps=velocity))
    return bodies


def _bars(scenario: Scenario, scene: BarsScene) -> tuple[list[Body], list[Attachment]]:
    s, gap = scene.block_size_m, scene.gap_m
    particles = scenario.particles(scene.block_particles)
    mat = scenario.material
    per_column = math.ceil(len(scene.bar_blocks) / 2)  # bars in two columns on the wall
    base_z = scenario.world.floor_z_m + 0.5 + per_column * scene.bar_spacing_m
    bodies: list[Body] = []
    attachments: list[Attachment] = []
    for bar, blocks in enumerate(scene.bar_blocks):
        col, row = divmod(bar, per_column)
        y = col * scene.bar_spacing_m
        z = base_z - row * scene.bar_spacing_m
        for k in range(blocks):
            mesh = voxel_mesh("box", particles, (s, s, s), (k * (s + gap), y, z))
            fixed = np.flatnonzero(mesh.points[:, 0] <= 1e-9) if k == 0 else None
            bodies.append(Body(kind="fem", mesh=mesh, young_Pa=mat.young_Pa,
                               poisson=mat.poisson, density_kgpm3=mat.density_kgpm3,
                               fixed=fixed if fixed is not None else np.zeros(0, np.int64)))
            if k:
                attachments.append(_tie(bodies[-2], bodies[-1], len(bodies) - 2, gap,
                                        scene.attach_stiffness_Npm3, s))
    return bodies, attachments


def _tie(left: Body, right: Body, a: int, gap: float, stiffness_Npm3: float,
         size: float) -> Attachment:
    """Springs across the gap between the +x face of ``left`` and the -x face of ``right``."""
    pl, pr = left.mesh.points, right.mesh.points
    face_l = np.flatnonzero(pl[:, 0] >= pl[:, 0].max() - 1e-9)
    face_r = np.flatnonzero(pr[:, 0] <= pr[:, 0].min() + 1e-9)
    x = np.r_[pl, pr]
    i, j = attach_faces(x, face_l, face_r + len(pl), reach_m=1.5 * gap + 1e-9)
    k = np.full(len(i), stiffness_Npm3 * size * size / max(len(i), 1))
    return Attachment(a=a, b=a + 1, nodes_a=i, nodes_b=j - len(pl), stiffness_Npm=k)
