"""Each advice-operator's mathematics on hand-computed segments; registry; errors."""


import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from aopi_hw.errors import OperatorError
from aopi_hw.learning import operators as ops
from aopi_hw.learning.observation import observe_batch
from aopi_hw.learning.operators import (
    OPERATORS,
    OperatorSpec,
    Segment,
    apply,
    get,
    list_operators,
)
from rmp_can.errors import ConfigurationError
from rmp_can.limits import MotionLimits


def seg(v, w, goal=(2.0, 1.0, 0.5)):
    v = np.asarray(v, dtype=float)
    w = np.broadcast_to(np.asarray(w, dtype=float), v.shape)
    n = v.shape[0]
    poses = np.column_stack([np.linspace(0, 1, n), np.zeros(n), np.linspace(0, 0.3, n)])
    return Segment(observe_batch(poses, goal), np.column_stack([v, w]), poses, np.array(goal), np.arange(n) / 30.0)


def test_op7_accelerate_is_the_papers_ramp():
    s = seg(np.full(10, 0.1), 0.2)
    out = get(7)(s, "ac")
    np.testing.assert_allclose(out.actions[:, 0], 0.1 * np.array([1.1, 1.2, 1.3, 1.4, 1.5, 1.6, 1.7, 1.8, 1.9, 2.0]))
    np.testing.assert_array_equal(out.actions[:, 1], 0.2)
    np.testing.assert_array_equal(out.observations, s.observations)


def test_op7_decelerate_mirrors_the_ramp():
    out = get(7)(seg(np.full(10, 0.5), -0.1), "de")
    np.testing.assert_allclose(out.actions[:, 0], 0.5 * np.array([0.9, 0.8, 0.7, 0.6, 0.5, 0.4, 0.3, 0.2, 0.1, 0.0]), atol=1e-15)
    np.testing.assert_array_equal(out.actions[:, 1], -0.1)


def test_op7_ramp_for_other_lengths_and_clipping():
    out = get(7)(seg([0.2, 0.2, 0.2, 0.2], 0.0), "ac")
    np.testing.assert_allclose(out.actions[:, 0], 0.2 * np.array([1.25, 1.5, 1.75, 2.0]))
    out = get(7)(seg([0.8, 0.8], 0.0), "ac")  # 1.2 and 1.6 m/s exceed the 1.0 m/s limit
    np.testing.assert_allclose(out.actions[:, 0], [1.0, 1.0])
    out = get(7)(seg([-0.4, -0.4], 0.0), "ac")  # reversing speeds up in reverse
    np.testing.assert_allclose(out.actions[:, 0], [-0.6, -0.8])


def test_op1_no_turning_and_op5_no_translation_and_op8_stop():
    s = seg([0.3, 0.4, 0.5], [0.1, -0.2, 0.3])
    a1 = get(1)(s).actions
    np.testing.assert_array_equal(a1, [[0.3, 0.0], [0.4, 0.0], [0.5, 0.0]])
    a5 = get(5)(s).actions
    np.testing.assert_array_equal(a5, [[0.0, 0.1], [0.0, -0.2], [0.0, 0.3]])
    np.testing.assert_array_equal(get(8)(s).actions, np.zeros((3, 2)))
    for n in (1, 5, 8):
        np.testing.assert_array_equal(get(n)(s).observations, s.observations)


def test_op2_start_turning_directions():
    s = seg([0.3, 0.3], [0.0, -0.4])
    # half the session's default yaw-rate limit (1.0 rad/s, the safety layer's)
    np.testing.assert_allclose(get(2)(s, "ccw").actions, [[0.3, 0.5], [0.3, 0.5]])
    np.testing.assert_allclose(get(2)(s, "cw").actions, [[0.3, -0.5], [0.3, -0.5]])
    lim = MotionLimits(max_linear_mps=1.0, max_yaw_rate_radps=2.0)
    np.testing.assert_allclose(get(2)(s, "CCW", lim).actions[:, 1], [1.0, 1.0])


def test_op3_smooth_rotational_speed_hand_values():
    s = seg([0.1, 0.1, 0.1], [0.0, 0.0, 0.9])
    np.testing.assert_allclose(get(3)(s).actions, [[0.1, 0.3]] * 3)  # window covers all 3 points
    w = np.zeros(12)
    w[0] = 1.2
    out = get(3)(seg(np.full(12, 0.2), w)).actions[:, 1]
    # half-width 5: point k averages points max(0,k-5)..min(11,k+5)
    expected = [1.2 / 6, 1.2 / 7, 1.2 / 8, 1.2 / 9, 1.2 / 10, 1.2 / 11, 0, 0, 0, 0, 0, 0]
    np.testing.assert_allclose(out, expected, atol=1e-15)
    np.testing.assert_array_equal(get(3)(seg(np.full(12, 0.2), w)).actions[:, 0], 0.2)


def test_op6_smooth_translational_speed_hand_values():
    out = get(6)(seg([0.0, 0.6, 0.0, 0.0], 0.1)).actions
    np.testing.assert_allclose(out[:, 0], [0.15, 0.15, 0.15, 0.15])
    np.testing.assert_allclose(out[:, 1], 0.1)


def test_op4_turn_tightness():
    s = seg([0.5, 0.5], [0.4, -0.3])
    more = get(4)(s, "more").actions
    np.testing.assert_allclose(more, [[0.5, 0.6], [0.5, -0.45]])
    less = get(4)(s, "less").actions
    np.testing.assert_allclose(less, [[0.5, 0.4 / 1.5], [0.5, -0.2]])
    # radius v/w shrinks by 1.5 for "more"
    assert (0.5 / more[0, 1]) == pytest.approx((0.5 / 0.4) / 1.5)


def test_op4_keeps_the_radius_at_the_yaw_limit():
    out = get(4)(seg([0.5], [0.9]), "more").actions[0]
    # 1.35 rad/s > 1.0 (the default limit): w clipped to 1.0 and v scaled by 1.0/1.35 so v/w
    # is still (0.5/0.9)/1.5
    np.testing.assert_allclose(out, [0.5 * 1.0 / 1.35, 1.0])
    assert out[0] / out[1] == pytest.approx((0.5 / 0.9) / 1.5)


def test_op0_reset_goal_recomputes_observations():
    s = seg([0.2, 0.2, 0.2], 0.1)
    out = get(0)(s, (3.0, -1.0, 1.0))
    np.testing.assert_allclose(out.observations, observe_batch(s.poses, [3.0, -1.0, 1.0]))
    np.testing.assert_array_equal(out.goal, [3.0, -1.0, 1.0])
    np.testing.assert_array_equal(out.actions, s.actions)
    np.testing.assert_array_equal(out.poses, s.poses)
    # default: the segment's last pose; the first observation then points at it
    d = get(0)(s)
    np.testing.assert_array_equal(d.goal, s.poses[-1])
    assert d.observations[-1, 0] == 0.0 and d.observations[-1, 1] == 0.0
    with pytest.raises(OperatorError):
        get(0)(s, (1.0, float("nan"), 0.0))
    with pytest.raises(OperatorError):
        get(0)(s, "north")


def test_apply_slices_half_open_and_defaults_goal_to_run_end():
    run = seg(np.linspace(0.1, 0.5, 8), 0.0)
    out = apply(7, run, 2, 6, "ac")
    assert len(out) == 4
    np.testing.assert_allclose(out.actions[:, 0], run.actions[2:6, 0] * [1.25, 1.5, 1.75, 2.0])
    r0 = apply("reset_goal", run, 0, 3)
    np.testing.assert_array_equal(r0.goal, run.poses[-1])  # the execution's final pose, not the segment's
    np.testing.assert_allclose(r0.observations, observe_batch(run.poses[0:3], run.poses[-1]))


@pytest.mark.parametrize("start, end", [(3, 3), (4, 2), (-1, 3), (0, 9), (True, 3), (0.5, 3)])
def test_apply_rejects_bad_segments(start, end):
    run = seg(np.full(8, 0.2), 0.0)
    with pytest.raises(OperatorError):
        apply(1, run, start, end)


@pytest.mark.parametrize("number, param", [(2, None), (2, "left"), (4, 3), (7, "up"), (1, "x"), (8, 1.0)])
def test_bad_parameters(number, param):
    with pytest.raises(OperatorError) as info:
        get(number)(seg([0.2, 0.2], 0.1), param)
    assert str(number) in str(info.value)


def test_segment_validation():
    with pytest.raises(OperatorError):
        Segment(np.zeros((0, 3)), np.zeros((0, 2)), np.zeros((0, 3)), np.zeros(3), np.zeros(0))
    with pytest.raises(OperatorError):
        Segment(np.zeros((2, 3)), np.zeros((3, 2)), np.zeros((2, 3)), np.zeros(3), np.zeros(2))
    with pytest.raises(OperatorError):
        Segment(np.zeros((2, 3)), np.zeros((2, 2)), np.zeros((2, 3)), np.zeros(3), np.array([1.0, 0.0]))
    with pytest.raises(OperatorError):
        get(1)("not a segment")
    with pytest.raises(ConfigurationError):
        MotionLimits(max_linear_mps=-1.0)
    with pytest.raises(OperatorError, match="MotionLimits"):
        get(1)(seg([0.3], [0.1]), None, (1.0, 1.0))


def test_operators_are_pure():
    s = seg([0.3, 0.4], [0.1, 0.2])
    before = s.actions.copy()
    for spec in OPERATORS.values():
        spec(s, spec.choices[0] if spec.choices else None)
    np.testing.assert_array_equal(s.actions, before)
    with pytest.raises(ValueError):
        s.actions[0, 0] = 1.0


def test_registry_numbers_names_kinds():
    specs = list_operators()
    assert [s.number for s in specs] == list(range(9))
    assert [s.kind for s in specs] == ["observation"] + ["action"] * 8
    assert {s.number: s.choices for s in specs if s.choices} == {2: ("cw", "ccw"), 4: ("less", "more"), 7: ("ac", "de")}
    assert get("7") is get(7) is get("Translational-Acceleration") is OPERATORS[7]
    assert get("stop all motion").number == 8
    with pytest.raises(OperatorError):
        get(9)
    with pytest.raises(OperatorError):
        get("fly")


class FakeEP:
    def __init__(self, name, load):
        self.name = name
        self._load = load

    def load(self):
        return self._load()


def test_plugins_are_loaded_and_broken_ones_logged(monkeypatch, caplog):
    def boom():
        raise ImportError("missing module")

    extra = OperatorSpec(20, "reverse", "Reverse", "action", None,
                         lambda s, p, lim: s.with_actions(-np.asarray(s.actions)))
    clash = OperatorSpec(7, "another_seven", "Clash", "action", None, lambda s, p, lim: s)
    eps = [FakeEP("broken", boom), FakeEP("good", lambda: extra), FakeEP("clash", lambda: clash),
           FakeEP("wrong_type", lambda: 42)]
    monkeypatch.setattr(ops, "entry_points", lambda group: eps if group == ops.ENTRY_POINT_GROUP else [])
    monkeypatch.setattr(ops, "_registry", None)
    assert get(20) is extra
    np.testing.assert_allclose(get("reverse")(seg([0.2], [0.1])).actions, [[-0.2, -0.1]])
    assert get(7) is OPERATORS[7]
    assert [s.number for s in list_operators()] == list(range(9)) + [20]
    text = caplog.text
    assert "broken" in text and "clash" in text and "wrong_type" in text


@settings(max_examples=60, deadline=None)
@given(
    st.lists(st.tuples(st.floats(-3, 3), st.floats(-5, 5)), min_size=1, max_size=15),
    st.sampled_from(range(9)),
)
def test_every_operator_respects_limits(actions, number):
    a = np.array(actions)
    s = seg(a[:, 0], a[:, 1])
    lim = MotionLimits(0.8, 1.2)
    spec = get(number)
    for param in spec.choices or (None,):
        out = spec(s, param, lim)
        assert len(out) == len(s)
        assert np.all(np.abs(out.actions[:, 0]) <= 0.8) and np.all(np.abs(out.actions[:, 1]) <= 1.2)
        assert np.all(np.isfinite(out.observations))
