"""Memory of the cached contact configurations, and how much of it is constants.

Run:  .venv/bin/python benchmarks/bench_memory.py [--out docs/benchmarks/memory.md]

Each configuration (one per contact node, all built ahead of contact on meshes up to 2000
nodes) owns its mesh: the state (positions, velocities) and the constant arrays (rest
positions, masses, spring constants, edges, rest lengths, levels). The table says what a
split of constants from state (warp.sim's Model/State) could share: only the coarse part
outside the subdivided area is the same from one configuration to the next.
"""
import argparse
import os
import sys
import tracemalloc

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from benchmarks.common import emit, machine  # noqa: E402
from hapticsub_ros.core.files.config import load_scene, load_tissue  # noqa: E402
from hapticsub_ros.core.sim.simulator import build_simulator  # noqa: E402

STATE = ('node_pos', 'node_vel')


def row(name):
    scene = load_scene(name)
    tissue = load_tissue(scene.tissue)
    build_simulator(scene, tissue).step(np.ones(3))   # kernels compiled before measuring
    tracemalloc.start()
    sim = build_simulator(scene, tissue)
    before = tracemalloc.get_traced_memory()[0]
    sim.precompute()
    total = tracemalloc.get_traced_memory()[0] - before
    tracemalloc.stop()
    count = len(sim.configs)
    cfg = sim.configs.get(scene.contact_node)
    mesh = cfg.mesh
    arrays = {k: v.nbytes for k, v in vars(mesh).items() if isinstance(v, np.ndarray)}
    state = sum(arrays[k] for k in STATE)
    constants = sum(arrays.values()) - state
    coarse = sim.coarse.n_nodes
    # The nodes outside the subdivided area: their constants are the coarse mesh's.
    shared = 1.0 - cfg.refinement.n_area_fine / mesh.n_nodes
    return (f'| {name} | {coarse} | {count} | {total / 1e6:.1f} | {total / count / 1e3:.0f} | '
            f'{mesh.n_nodes} | {constants / 1e3:.1f} | {state / 1e3:.1f} | '
            f'{100 * shared:.0f}% | {100 * shared * constants * count / total:.0f}% |')


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--out', default=None, help='markdown file to write')
    args = parser.parse_args()
    lines = ['# Memory of the contact configurations', '',
             'Command: `.venv/bin/python benchmarks/bench_memory.py --out docs/benchmarks/memory.md`',
             '',
             f'Machine: {machine()}. tracemalloc over `Simulator.precompute()`.', '',
             '| scene | coarse nodes | configurations | MB | kB each | nodes of one | '
             'its constants kB | its state kB | of its nodes outside the area | a split '
             'could save at most |', '| --- ' * 10 + '|']
    lines += [row(name) for name in ('flat_patch', 'organ_cap', 'hemisphere')]
    lines += ['', "A configuration's constants differ from the next one's wherever its "
              "subdivided area is (new nodes and edges, the area's K'h and K'm); only the "
              'nodes outside the area hold the coarse constants. Sharing those would take an '
              'overlay layout and an index indirection in every kernel, which the step has '
              'none of now, to save at most the last column (the outside nodes\' share of '
              'the constants, of all the configurations hold): the constants stay in each '
              'configuration.']
    emit('\n'.join(lines) + '\n', args.out)


if __name__ == '__main__':
    main()
