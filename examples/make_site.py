"""Regenerate ``site.obj``, the small terrain mesh of ``mesh_site.toml``.

    python examples/make_site.py

A 10 m x 6 m patch of seeded hills (0.3 m relief) with a ridge across it,
triangulated at 0.25 m and written with trimesh (z up, metres).
"""

from pathlib import Path

import numpy as np
import trimesh

from mass_net import terrain


def main():
    surface = terrain.hills((10.0, 6.0), 0.3, seed=7, spacing=0.25, origin=(-5.0, -3.0))
    v = np.asarray(surface.vertices, np.float64).copy()
    v[:, 2] += 0.15 * np.exp(-((v[:, 0] - 1.0) ** 2) / (2 * 0.6**2))  # a gentle ridge across the path
    mesh = trimesh.Trimesh(vertices=np.round(v, 4), faces=surface.faces, process=False)
    out = Path(__file__).with_name("site.obj")
    mesh.export(out)
    print(f"wrote {out} ({len(mesh.vertices)} vertices, {len(mesh.faces)} faces)")


if __name__ == "__main__":
    main()
