"""A table built on one machine is the table built on the next.

The force sums' rounding differs between CPUs (FMA, vector width, the compiler's order of
the sums), so a stopping rule at the round-off floor failed on one machine and passed on
another. Here the problem is perturbed at round-off level three ways, each standing in for
another machine: the rest positions jittered by a few ulps, the springs summed in another
order (faces, hence edges, shuffled), and numba's code generated for a generic x86-64 CPU
(no FMA, no AVX) in a fresh process. Every table must agree to 1e-9 relative, with no
exception.
"""
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from hapticsub_ros.core.statics.lut_calibration import Calibrator
from hapticsub_ros.core.surface.mesh import flat_patch, make_mesh

GRID = [0.02, 0.1, 0.3, 0.5, 0.8, 1.0]
RINGS = (1, 2)
CONSTANTS = dict(kh=60.0, km=60.0, mass=1e-3, damping=0.2)

TABLE_SCRIPT = '''
import json, sys
import numpy as np
from hapticsub_ros.core.statics.lut_calibration import Calibrator
from hapticsub_ros.core.surface.mesh import flat_patch, make_mesh
v, f = flat_patch(4, 0.03)
cal = Calibrator(make_mesh(v, f, **json.loads(sys.argv[1])), 0)
res = cal.run(json.loads(sys.argv[2]), rings=tuple(json.loads(sys.argv[3])))
print(json.dumps({str(k): list(map(float, v[0])) for (k, _q), v in res.fixed_ratio.items()}))
'''


def table(vertices, faces, node=0):
    res = Calibrator(make_mesh(vertices, faces, **CONSTANTS), node).run(GRID, rings=RINGS)
    return {k: np.asarray(v[0]) for (k, _q), v in res.fixed_ratio.items()}


@pytest.fixture(scope='module')
def reference():
    v, f = flat_patch(4, 0.03)
    return table(v, f)


def assert_same(got, ref):
    for k in RINGS:
        assert np.isfinite(got[k]).all()
        np.testing.assert_allclose(got[k], ref[k], rtol=1e-9, atol=0)


def test_rest_positions_jittered_by_a_few_ulps_give_the_same_table(reference):
    v, f = flat_patch(4, 0.03)
    rng = np.random.default_rng(11)
    jittered = v * (1.0 + np.finfo(float).eps * rng.integers(-4, 5, v.shape))
    assert np.any(jittered != v)
    assert_same(table(jittered, f), reference)


def test_springs_summed_in_another_order_give_the_same_table(reference):
    v, f = flat_patch(4, 0.03)
    shuffled = np.random.default_rng(3).permutation(f)
    assert_same(table(v, shuffled), reference)


@pytest.mark.slow
def test_numba_code_for_a_generic_cpu_gives_the_same_table(reference, tmp_path):
    """A fresh process whose kernels numba compiles for a generic x86-64 CPU (its own cache
    folder, so nothing compiled for this CPU is reused)."""
    env = dict(os.environ, NUMBA_CPU_NAME='generic', NUMBA_CPU_FEATURES='',
               NUMBA_CACHE_DIR=str(tmp_path / 'numba'))
    out = subprocess.run([sys.executable, '-c', TABLE_SCRIPT, json.dumps(CONSTANTS),
                          json.dumps(GRID), json.dumps(list(RINGS))], env=env,
                         capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    got = {int(k): np.array(v) for k, v in json.loads(out.stdout.splitlines()[-1]).items()}
    assert_same(got, reference)
