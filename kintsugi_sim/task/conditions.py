"""Task conditions: clutter layouts and per-episode physics profiles (paper Table I, docs/method.md §4).

A :class:`Condition` fixes everything that is shared by all episodes of one evaluation cell: the clutter
seed (distractor layout and distractor object family), the object scale, and the physics profile from
which each episode draws its friction and mass multiplier.  The *nominal* condition has no clutter and
fixed physics.

Object families (:data:`OBJECT_FAMILIES`): ``"cube"`` (edge 0.048 m at scale 1) and ``"cylinder"``
(diameter and height 0.048 m at scale 1, upright).  The target is always the task's cube family; the
distractors of a Protocol G condition share one family, drawn from the clutter seed
(:func:`distractor_family_for_seed`), and the target's scale.

MuJoCo has one sliding-friction coefficient per geom, not PhysX's static/dynamic pair.  We draw both
coefficients (they are recorded in every snapshot and episode), and write the **static** coefficient into
MuJoCo's sliding friction because holding a grasped cube is a static-friction problem.  The target geom
gets a higher contact ``priority`` than every other geom, so its friction is the one MuJoCo uses in each
of its contacts (MuJoCo otherwise takes the maximum of the two geoms' values).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kintsugi_stats.condition_ids import protocol_g_condition_id

#: Nominal target: a cube of edge 0.048 m (Isaac Lab's DexCube at scale 0.8) and mass 0.1 kg.
NOMINAL_CUBE_HALF_SIZE_M = 0.024
NOMINAL_CUBE_MASS_KG = 0.1
NOMINAL_FRICTION = 1.0

#: Clutter is placed on the table in this rectangle (world x, y in metres).
CLUTTER_X_RANGE_M = (0.30, 0.70)
CLUTTER_Y_RANGE_M = (-0.40, 0.40)
#: Minimum centre-to-centre distance between any two objects on the table (m), for clutter and target.
MIN_OBJECT_SEPARATION_M = 0.10

#: Distractor object families the scene builder can compose (the target family is always "cube").
OBJECT_FAMILIES = ("cube", "cylinder")
#: Spawn key of the family draw under a clutter seed (the layout uses the bare seed).
_FAMILY_STREAM = 1

PROTOCOL_G_CLUTTER_SEEDS = (20261706, 20261707, 20261708, 20261709)
PROTOCOL_G_TARGET_SCALE = 1.23
PROTOCOL_G_NUM_DISTRACTORS = 4


@dataclass(frozen=True)
class PhysicsProfile:
    """Ranges (inclusive, uniform) from which one episode draws its target physics.

    Attributes
    ----------
    name : str
        Profile identifier, e.g. ``"high_friction"``.
    static_friction, dynamic_friction : tuple of float
        (low, high) friction coefficients, dimensionless.
    mass_multiplier : tuple of float
        (low, high) factor applied to the target's nominal mass and inertia (uniform density scaling).
    """

    name: str
    static_friction: tuple[float, float]
    dynamic_friction: tuple[float, float]
    mass_multiplier: tuple[float, float]

    def __post_init__(self) -> None:
        for field in ("static_friction", "dynamic_friction", "mass_multiplier"):
            low, high = getattr(self, field)
            if not (0.0 < low <= high):
                raise ValueError(f"PhysicsProfile {self.name!r}: {field} must satisfy 0 < low <= high, "
                                 f"got ({low}, {high})")


NOMINAL_PROFILE = PhysicsProfile("nominal", (NOMINAL_FRICTION, NOMINAL_FRICTION),
                                 (NOMINAL_FRICTION, NOMINAL_FRICTION), (1.0, 1.0))
#: Paper Table I ("Protocol G physics profiles").
HIGH_FRICTION = PhysicsProfile("high_friction", (1.25, 1.35), (1.05, 1.15), (1.00, 1.20))
HEAVY_OBJECT = PhysicsProfile("heavy_object", (0.70, 0.90), (0.55, 0.75), (1.55, 1.70))


@dataclass(frozen=True)
class EpisodePhysics:
    """Physics drawn for one episode of one slot (part of the slot's snapshot).

    Attributes
    ----------
    static_friction, dynamic_friction : float
        Drawn coefficients (dimensionless); the static one is MuJoCo's sliding friction of the target.
    mass_multiplier : float
        Factor on the target's nominal mass and inertia.
    """

    static_friction: float
    dynamic_friction: float
    mass_multiplier: float

    def as_array(self) -> np.ndarray:
        """Return ``[static_friction, dynamic_friction, mass_multiplier]`` as float64, shape (3,)."""
        return np.array([self.static_friction, self.dynamic_friction, self.mass_multiplier], dtype=np.float64)


@dataclass(frozen=True)
class Condition:
    """One evaluation condition: clutter layout + object family/scale + physics profile.

    Attributes
    ----------
    condition_id : str
        Stable identifier written to every table row.
    clutter_seed : int or None
        Seed of the distractor layout; ``None`` means no distractors.
    num_distractors : int
        Number of distractor objects (same family as the target).
    object_family : str
        Family of the target; ``"cube"`` (the task's object) is the only target family.
    target_scale : float
        Linear scale of the target (and of the distractors) relative to the nominal 0.048 m object.
    profile : PhysicsProfile
        Per-episode physics ranges.
    distractor_family : str
        Family of all distractors, one of :data:`OBJECT_FAMILIES`.
    """

    condition_id: str
    clutter_seed: int | None = None
    num_distractors: int = 0
    object_family: str = "cube"
    target_scale: float = 1.0
    profile: PhysicsProfile = NOMINAL_PROFILE
    distractor_family: str = "cube"

    def __post_init__(self) -> None:
        if self.object_family != "cube":
            raise ValueError(f"Condition {self.condition_id!r}: object_family {self.object_family!r} is not "
                             "implemented for the target (only 'cube')")
        if self.distractor_family not in OBJECT_FAMILIES:
            raise ValueError(f"Condition {self.condition_id!r}: distractor_family {self.distractor_family!r} "
                             f"is not one of {OBJECT_FAMILIES}")
        if not (0.5 <= self.target_scale <= 1.5):
            raise ValueError(f"Condition {self.condition_id!r}: target_scale {self.target_scale} outside "
                             "[0.5, 1.5] (the open gripper spans 0.08 m)")
        if self.num_distractors < 0 or (self.num_distractors > 0 and self.clutter_seed is None):
            raise ValueError(f"Condition {self.condition_id!r}: num_distractors={self.num_distractors} needs "
                             "a clutter_seed")

    @property
    def target_half_size(self) -> float:
        """Half edge of the target cube in metres."""
        return NOMINAL_CUBE_HALF_SIZE_M * self.target_scale

    @property
    def distractor_half_size(self) -> float:
        """Half extent of a distractor in metres: half edge (cube) or radius = half height (cylinder)."""
        return NOMINAL_CUBE_HALF_SIZE_M * self.target_scale

    @property
    def distractor_footprint_radius(self) -> float:
        """Radius (m) of the circle that contains a distractor's footprint on the table, any yaw."""
        half = self.distractor_half_size
        return half * np.sqrt(2.0) if self.distractor_family == "cube" else half

    def sample_physics(self, rng: np.random.Generator) -> EpisodePhysics:
        """Draw one episode's physics from :attr:`profile` (uniform in each range)."""
        p = self.profile
        return EpisodePhysics(float(rng.uniform(*p.static_friction)), float(rng.uniform(*p.dynamic_friction)),
                              float(rng.uniform(*p.mass_multiplier)))

    def distractor_layout(self) -> np.ndarray:
        """Distractor centres on the table, shape (num_distractors, 3): x (m), y (m), yaw (rad).

        Placed by rejection sampling from :attr:`clutter_seed` so that no two objects are closer than
        ``MIN_OBJECT_SEPARATION_M``; deterministic for a given seed.
        """
        if self.num_distractors == 0:
            return np.zeros((0, 3))
        rng = np.random.default_rng(np.random.SeedSequence(self.clutter_seed))
        placed: list[np.ndarray] = []
        for _ in range(10_000):
            xy = np.array([rng.uniform(*CLUTTER_X_RANGE_M), rng.uniform(*CLUTTER_Y_RANGE_M)])
            yaw = rng.uniform(-np.pi / 4, np.pi / 4)
            if all(np.linalg.norm(xy - q[:2]) >= MIN_OBJECT_SEPARATION_M for q in placed):
                placed.append(np.array([xy[0], xy[1], yaw]))
                if len(placed) == self.num_distractors:
                    return np.stack(placed)
        raise RuntimeError(f"Condition {self.condition_id!r}: could not place {self.num_distractors} "
                           "distractors without overlap")


NOMINAL = Condition("nominal")


def distractor_family_for_seed(clutter_seed: int) -> str:
    """The distractor family of a clutter seed: a uniform draw from :data:`OBJECT_FAMILIES`.

    Drawn from ``SeedSequence(clutter_seed, spawn_key=(1,))``, a stream apart from the layout's.
    """
    rng = np.random.default_rng(np.random.SeedSequence(int(clutter_seed), spawn_key=(_FAMILY_STREAM,)))
    return OBJECT_FAMILIES[int(rng.integers(len(OBJECT_FAMILIES)))]


def protocol_g_conditions() -> list[Condition]:
    """The eight Protocol G conditions: clutter seeds 20261706–20261709 × {high friction, heavy object}.

    Order: clutter seed major, then high friction before heavy object (the paper's Table III order, which
    is also the round-robin order of the frozen-set selection).
    """
    return [Condition(protocol_g_condition_id(seed, profile.name), clutter_seed=seed,
                      num_distractors=PROTOCOL_G_NUM_DISTRACTORS, target_scale=PROTOCOL_G_TARGET_SCALE,
                      profile=profile, distractor_family=distractor_family_for_seed(seed))
            for seed in PROTOCOL_G_CLUTTER_SEEDS for profile in (HIGH_FRICTION, HEAVY_OBJECT)]


def condition_by_id(condition_id: str) -> Condition:
    """Look up the nominal or a Protocol G condition by its id; raises ``KeyError`` naming the id."""
    known = {c.condition_id: c for c in [NOMINAL, *protocol_g_conditions()]}
    if condition_id not in known:
        raise KeyError(f"unknown condition_id {condition_id!r}; known: {sorted(known)}")
    return known[condition_id]
