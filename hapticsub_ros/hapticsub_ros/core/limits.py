"""The largest sizes the package reads: every count a scene or mesh file declares is checked
against these before anything of that size is allocated, and the message names the limit.

Chosen from what the product runs, with room to spare: the shipped scenes have 127 (flat
patch, 6 rings) to 331 nodes (hemisphere, 3 subdivisions), the scaling benchmark steps a
10242-node icosphere (5 subdivisions), and an organ surface a lab brings has a few thousand
vertices (2194 for one liver scan). The limits allow about twenty times the benchmark's
mesh; refusing a file at a limit takes milliseconds.
"""
import os

MAX_NODES = 200_000
"""Vertices of a mesh, built or read from a file."""

MAX_TRIANGLES = 2 * MAX_NODES
"""Triangles of a mesh (a closed surface of N vertices has 2 N - 4)."""

MAX_FLAT_PATCH_RINGS = 257
"""A flat patch's rings: 1 + 3 r (r + 1) nodes, 198919 at 257 (core/surface/mesh.flat_patch)."""

MAX_ICOSPHERE_SUBDIVISIONS = 7
"""An icosphere's subdivisions: 10 4^s + 2 nodes, 163842 at 7 (the hemisphere builds the
whole sphere first)."""

MAX_MESH_FILE_BYTES = 256 * 2 ** 20
"""A mesh file [bytes]: an ASCII OBJ of MAX_NODES vertices with normals, texture
coordinates and MAX_TRIANGLES faces is about 50 MB."""

MAX_YAML_FILE_BYTES = 64 * 2 ** 20
"""A scene or tissue file [bytes]: a tissue with per-node factors for three scenes is about
0.6 MB."""

MAX_YAML_DEPTH = 32
"""Levels of mappings and lists in a scene or tissue file (a shipped tissue has 10), so
that nothing that walks a loaded document (the pickled table the point contact's cache key
hashes, a copy) runs out of stack."""


def check_file(path, limit, kind, error):
    """Refuse a file that is missing or larger than `limit` [bytes] before it is read: one
    `error` line naming the file (`kind`: 'mesh', 'scene', 'tissue')."""
    if not os.path.isfile(path):
        raise error(f'{path}: no such {kind} file')
    size = os.path.getsize(path)
    if size > limit:
        raise error(f'{path}: {size} bytes, more than the {limit} a {kind} file may have '
                    '(core/limits.py)')
