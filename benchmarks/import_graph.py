"""The core's import graph, counted from the code: modules, arrows between them (lazy imports
inside functions count), the longest chain of imports, and the arrows between rooms.

    .venv/bin/python benchmarks/import_graph.py [PATH_OF_A_CORE_FOLDER]

The default is this checkout's `hapticsub_ros/hapticsub_ros/core`; give another tree's core
folder (a `git archive` of an older commit) to compare.
"""
import ast
import functools
import os
import sys

HERE = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DEFAULT = os.path.join(HERE, 'hapticsub_ros', 'hapticsub_ros', 'core')


def core_modules(core):
    """{dotted name below the core ('springs', 'step.held'): path}; packages' __init__ as
    the package's name."""
    out = {}
    for root, _dirs, files in os.walk(core):
        for name in files:
            if name.endswith('.py'):
                rel = os.path.relpath(os.path.join(root, name), core)[:-3].replace(os.sep, '.')
                rel = rel[:-len('.__init__')] if rel.endswith('.__init__') else rel
                if rel != '__init__':
                    out[rel] = os.path.join(root, name)
    return out


def arrows(core):
    """{module: set of core modules it imports}."""
    mods = core_modules(core)
    prefix = 'hapticsub_ros.core.'
    graph = {}
    for m, path in mods.items():
        names = set()
        for node in ast.walk(ast.parse(open(path, encoding='utf-8').read())):
            if isinstance(node, ast.Import):
                names |= {a.name for a in node.names}
            elif isinstance(node, ast.ImportFrom) and node.module:
                names.add(node.module)
                names |= {f'{node.module}.{a.name}' for a in node.names}
        found = {n[len(prefix):] for n in names if n.startswith(prefix)}
        # A package imported on the way to its submodule is no arrow of its own.
        found = {t for t in found if t in mods}
        graph[m] = {t for t in found if t != m
                    and not any(u.startswith(t + '.') for u in found)}
    return graph


def longest_chain(graph):
    @functools.lru_cache(maxsize=None)
    def depth(m):
        return 1 + max((depth(t) for t in graph[m]), default=0)
    start = max(graph, key=depth)
    chain = [start]
    while graph[chain[-1]]:
        chain.append(max(graph[chain[-1]], key=depth))
    return chain


def room(module):
    return module.split('.')[0] if '.' in module else 'shared'


def main(argv):
    core = argv[1] if len(argv) > 1 else DEFAULT
    graph = arrows(core)
    chain = longest_chain(graph)
    n_arrows = sum(len(t) for t in graph.values())
    print(f'core: {core}')
    print(f'| modules | arrows | longest chain (modules) |\n| --- | --- | --- |\n'
          f'| {len(graph)} | {n_arrows} | {len(chain)} |')
    print('longest chain: ' + ' -> '.join(chain))
    between = {}
    for m, ts in graph.items():
        for t in ts:
            if room(m) != room(t):
                between[(room(m), room(t))] = between.get((room(m), room(t)), 0) + 1
    if any(r != 'shared' for pair in between for r in pair):
        print('\n| from room | to room | arrows |\n| --- | --- | --- |')
        for (a, b), n in sorted(between.items()):
            print(f'| {a} | {b} | {n} |')


if __name__ == '__main__':
    main(sys.argv)
