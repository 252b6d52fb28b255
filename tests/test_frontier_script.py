"""benchmarks/frontier.py's logic: every knob path builds its controller with the settings
it names, the envelope is the Pareto front, and dominance reports exactly the points no
APRMPC point is at least as good as in both."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

import aprmpc

_SPEC = importlib.util.spec_from_file_location(
    "frontier", Path(__file__).resolve().parent.parent / "benchmarks" / "frontier.py")
frontier = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(frontier)


@pytest.mark.parametrize(("controller", "path"),
                         [(c, p) for c in frontier.CONTROLLERS for p in frontier.PATHS[c]])
def test_every_path_builds_its_controller_with_the_settings_it_names(three_link, controller,
                                                                      path):
    """Each path's options are accepted by the controller at a bandwidth where every MPC has
    its terminal set, and say what the path's name says (bias off, bias bandwidth, loop
    bandwidth or the input weight alone)."""
    ref = aprmpc.default_reference(three_link)
    opts = frontier.knob(controller, 12.0, path)
    ctrl = aprmpc.make_controller(controller, three_link, ref, 0.01, **opts)
    if controller not in ("aprmpc", "ofmpc"):
        return
    cfg = ctrl.cfg
    bias, loop = frontier.MPC_PATHS[path]
    assert cfg.bias is (bias is not None)
    if bias is not None:
        assert cfg.bias_bandwidth == (12.0 if bias == "ω" else bias)
    assert (cfg.kf_bandwidth == 12.0) is loop
    assert cfg.r_weight == pytest.approx(frontier.Q_WEIGHT / 12.0**4)


def test_unknown_path_names_the_paths():
    with pytest.raises(ValueError, match="no knob path"):
        frontier.knob("ofmpc", 2.0, "no bias")  # offset-free MPC without its bias is MPC


_points = st.lists(st.tuples(st.floats(1.0, 1e4), st.floats(1e-6, 1.0)), min_size=1,
                   max_size=30)


@given(_points)
def test_envelope_is_the_pareto_front(points):
    """Every point has an envelope point at least as good in both; no envelope point has
    another strictly better in one and no worse in the other."""
    env = frontier.envelope(points)
    for x, y in points:
        assert any(ex <= x and ey <= y for ex, ey in env)
    for a in env:
        assert not any(b != a and b[0] <= a[0] and b[1] <= a[1] for b in env)


@given(_points, _points)
def test_dominance_reports_exactly_the_points_no_aprmpc_point_matches(apr, other):
    rows = ([{"controller": "aprmpc", "status": "complete", "iafv_tail": x, "rmse_tail": y}
             for x, y in apr]
            + [{"controller": "mpc", "status": "complete", "iafv_tail": x, "rmse_tail": y}
               for x, y in other])
    bad = {(r["iafv_tail"], r["rmse_tail"]) for r in frontier.dominance(rows)}
    for x, y in other:
        beaten = any(a <= x and b <= y for a, b in apr)
        assert ((x, y) in bad) is not beaten
