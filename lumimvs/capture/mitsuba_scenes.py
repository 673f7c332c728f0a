"""Scenes for the independent renderer (``lumimvs simulate --renderer mitsuba --scene NAME``).

Shapes and placements unlike the built-in ones. ``glossy`` maps our GGX material onto Mitsuba's
BSDFs (``mitsuba_render.bsdf_for_material``); the others carry Mitsuba's own BSDF families in
``mitsuba_bsdf`` (a rough aluminium conductor with its measured complex index, a rough plastic: a
GGX dielectric coat over a diffuse base with internal reflections). The conductor's ``material``
is a rough GGX stand-in so that our renderer can photograph it too, not an equivalent; the
plastic's is the same material in our terms (a ``coat_ior``, ``lumimvs.render.coat``).
"""

MITSUBA_SCENES = {
    # textureless and glossy, a shape the training scenes do not have
    "mitsuba-glossy-blob": {
        "name": "mitsuba-glossy-blob",
        "shape": {"type": "blob", "seed": 11, "bumps": 0.22},
        "size": 105, "center": [0, 0, 45],
        "material": {"type": "uniform", "rho_d": [0.3, 0.3, 0.32], "rho_s": 1.5, "alpha_x": 0.05, "alpha_y": 0.05},
    },
    # rough aluminium (Mitsuba's conductor Fresnel from the measured index of Al)
    "mitsuba-conductor-torus": {
        "name": "mitsuba-conductor-torus",
        "shape": {"type": "torus", "major_radius": 36, "minor_radius": 18, "tilt_deg": 35},
        "size": 110, "center": [0, 0, 40],
        "material": {"type": "uniform", "rho_d": [0.02, 0.02, 0.02], "rho_s": 10.0, "alpha_x": 0.1, "alpha_y": 0.1},
        "mitsuba_bsdf": {"type": "roughconductor", "material": "Al", "distribution": "ggx", "alpha": 0.1},
    },
    # rough plastic: a GGX dielectric coat (index 1.5) over an orange diffuse base
    "mitsuba-plastic-egg": {
        "name": "mitsuba-plastic-egg",
        "shape": {"type": "ellipsoid", "radii": [40, 46, 52]},
        "size": 110, "center": [0, 0, 45],
        "material": {"type": "uniform", "rho_d": [0.5, 0.32, 0.16], "rho_s": 1.0, "alpha_x": 0.08, "alpha_y": 0.08,
                     "coat_ior": 1.5},
        "mitsuba_bsdf": {"type": "roughplastic", "distribution": "ggx", "alpha": 0.08, "int_ior": 1.5,
                         "diffuse_reflectance": {"type": "rgb", "value": [0.5, 0.32, 0.16]}},
    },
}
