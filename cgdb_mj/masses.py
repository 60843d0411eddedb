"""Object masses for dynamic analysis: the YCB set's published masses where they exist, density otherwise.

Static analysis never uses the mass (ε depends on the contacts, the centre of mass and the max
radius only). Dynamic analysis does: the object's inertia resists the fingers, and the disturbance
test scales with the mass. The build gives every object the uniform density of
``objects.DEFAULT_DENSITY`` (1000 kg/m³) over its solid convex parts, which makes hollow or
packaged YCB objects far too heavy (the master chef can 1.2 kg instead of 0.414 kg, the cracker box
2.6 kg instead of 0.411 kg). For the YCB objects whose mass the set's authors published, the dynamic
analysis uses that mass instead, spread uniformly over the same parts (so the centre of mass is the
parts' and the inertia is scaled by the same factor); a model stored at scale s gets the published
mass times s³ (the real object's density).

Source: B. Calli, A. Walsman, A. Singh, S. Srinivasa, P. Abbeel, A. M. Dollar, "The YCB object and
model set: towards common benchmarks for manipulation research", ICAR 2015, Table I (the same
figures are in their IEEE Robotics & Automation Magazine article of September 2015, and on
ycbbenchmarks.com). Items that are one piece of a multi-piece object in the table (the cups, toy
airplane and Lego Duplo parts, the marbles, the coloured wood blocks) are left out: they take the
density.
"""

from __future__ import annotations

from cgdb_mj.objects import ObjectModel

# kg, at the real object's size (YCB's scale 1.0). Calli et al. 2015, Table I.
YCB_MASSES: dict[str, float] = {
    "002_master_chef_can": 0.414,
    "003_cracker_box": 0.411,
    "004_sugar_box": 0.514,
    "005_tomato_soup_can": 0.349,
    "006_mustard_bottle": 0.603,
    "007_tuna_fish_can": 0.171,
    "008_pudding_box": 0.187,
    "009_gelatin_box": 0.097,
    "010_potted_meat_can": 0.370,
    "011_banana": 0.066,
    "012_strawberry": 0.018,
    "013_apple": 0.068,
    "014_lemon": 0.029,
    "015_peach": 0.033,
    "016_pear": 0.049,
    "017_orange": 0.047,
    "018_plum": 0.025,
    "019_pitcher_base": 0.178,
    "021_bleach_cleanser": 1.131,
    "022_windex_bottle": 1.022,
    "024_bowl": 0.147,
    "025_mug": 0.118,
    "028_skillet_lid": 0.652,
    "029_plate": 0.279,
    "031_spoon": 0.030,
    "032_knife": 0.031,
    "033_spatula": 0.0515,
    "035_power_drill": 0.895,
    "036_wood_block": 0.729,
    "038_padlock": 0.208,
    "043_phillips_screwdriver": 0.097,
    "044_flat_screwdriver": 0.0984,
    "048_hammer": 0.665,
    "050_medium_clamp": 0.059,
    "051_large_clamp": 0.125,
    "052_extra_large_clamp": 0.202,
    "053_mini_soccer_ball": 0.123,
    "054_softball": 0.191,
    "055_baseball": 0.148,
    "056_tennis_ball": 0.058,
    "057_racquetball": 0.041,
    "058_golf_ball": 0.046,
    "061_foam_brick": 0.028,
    "071_nine_hole_peg_test": 1.435,
    "077_rubiks_cube": 0.252,
}

PUBLISHED = "ycb_published"
DENSITY = "density"


def dynamic_mass(name: str, scale: float, density_mass: float) -> tuple[float, str]:
    """The mass (kg) dynamic analysis gives model ``name`` at ``scale``, and its source:
    (published × scale³, "ycb_published") for a YCB object in the table, else
    (``density_mass``, "density")."""
    published = YCB_MASSES.get(name)
    if published is None:
        return float(density_mass), DENSITY
    return published * scale**3, PUBLISHED


def with_mass(obj: ObjectModel, mass: float) -> ObjectModel:
    """``obj`` with its parts' uniform density changed so that its mass is ``mass`` kg (centre of
    mass unchanged, inertia scaled)."""
    return obj.with_density(obj.density * mass / obj.mass)


def dynamic_object(db, name: str, scale: float = 1.0, obj: ObjectModel | None = None) -> ObjectModel:
    """The stored object ``name`` at ``scale`` with the mass dynamic analysis uses: the store's
    ``dynamics/mass`` when it has one, else :func:`dynamic_mass`. ``obj``: that stored model when
    the caller has it loaded already (``db.object_model(name, scale)``), so it is not read again."""
    if obj is None:
        obj = db.object_model(name, scale)
    mass = db.dynamic_mass(name, scale) if hasattr(db, "dynamic_mass") else None
    if mass is None:
        mass, _ = dynamic_mass(name, scale, obj.mass)
    return with_mass(obj, mass)
