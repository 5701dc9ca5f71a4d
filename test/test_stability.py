"""Stiff and extreme cases from the stability map (benchmarks/bench_stability.py)."""
import os
import sys

import pytest

from hapticsub_ros.tools.stability_runs import L, run

EXTREMES = [
    # k [N/m], m [kg], h [s], depth [m], speed [m/s]
    (1e5, 1e-6, 1e-3, 3 * L, 2.0),    # stiffest, lightest, fastest, deepest
    (1e5, 1e-1, 1e-3, 3 * L, 2.0),
    (1e4, 1e-6, 5e-3, 0.5 * L, 2.0),  # long step
    (1.0, 1e-6, 1e-3, 3 * L, 2.0),    # soft and light
    (1.0, 1e-1, 5e-3, 3 * L, 0.02),   # soft and heavy
    (1e3, 1e-4, 1e-4, 0.5 * L, 2.0),  # short step
]


@pytest.mark.parametrize('k, m, h, depth, speed', EXTREMES)
def test_automatic_choice_is_stable_on_extreme_cases(k, m, h, depth, speed):
    r = run(k, m, h, depth, speed, 'auto', max_steps=800)
    assert r['finite'], r
    assert r['energy_bounded'], r
    assert r['force_bounded'], r


@pytest.mark.parametrize('k, m, h, depth, speed', EXTREMES[:3])
def test_implicit_step_is_stable_on_stiff_cases(k, m, h, depth, speed):
    r = run(k, m, h, depth, speed, 'implicit', max_steps=800)
    assert r['stable'], r


def test_one_explicit_step_blows_up_where_auto_switches():
    bad = run(1e5, 1e-6, 1e-3, 3 * L, 2.0, 'symplectic', substeps=1, max_steps=200)
    assert not bad['stable']
    good = run(1e5, 1e-6, 1e-3, 3 * L, 2.0, 'auto', max_steps=200)
    assert good['stable'] and good['method'] == 'implicit'


def test_settled_force_matches_the_static_solution_on_a_stiff_case():
    r = run(1e4, 1e-4, 1e-3, 0.5 * L, 0.1, 'auto', max_steps=3000)
    assert r['settled'] and r['force_error'] < 1e-6, r
