"""stablescore: dense 3D character correspondence (Stable-SCore) in pure Rust.

Register a source mesh onto a target mesh of any topology, pose and body shape, and get a
dense map back as NumPy arrays::

    import stablescore
    reg = stablescore.register("source.obj", "target.obj")
    faces, bary = reg.correspondence          # per source vertex, a point on the target
    s2t, t2s = reg.point_map()                # the same as vertex indices (pyFM's p2p)
    reg.save("out")                           # what `stablescore register --out` writes

See ``help(stablescore.register)`` and docs/python.md.
"""

from ._stablescore import (
    Mesh,
    Plan,
    Registration,
    __version__,
    geodesic_error,
    load_mesh,
    register,
    retopo,
    transfer_rig,
    transfer_texture,
)

__all__ = [
    "Mesh",
    "Plan",
    "Registration",
    "__version__",
    "geodesic_error",
    "load_mesh",
    "register",
    "retopo",
    "transfer_rig",
    "transfer_texture",
]
