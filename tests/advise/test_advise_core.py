"""The UI-free advising model: selection, parameters, preview, commit, undo."""

from __future__ import annotations

import numpy as np
import pytest

from aopi_hw.advise.core import AdviceError, Advising, Selection, latest_execution_id, parse_param
from aopi_hw.learning.observation import observe_batch
from aopi_hw.learning.policy import LWLPolicy
from aopi_hw.store.dataset import Dataset

RAMP = np.array([1.1, 1.2, 1.3, 1.4, 1.5, 1.6, 1.7, 1.8, 1.9, 2.0])


def test_selection_parse_and_problems():
    assert Selection.parse(" 120 : 150 ") == Selection(120, 150)
    assert len(Selection(3, 7)) == 4 and str(Selection(3, 7)) == "3:7"
    for bad in ("120", "a:b", "1:2:3", ""):
        with pytest.raises(AdviceError):
            Selection.parse(bad)
    assert Selection(0, 40).problem(40) is None
    assert "empty" in Selection(5, 5).problem(40)
    assert "reversed" in Selection(9, 5).problem(40)
    assert "out of range" in Selection(30, 41).problem(40)
    assert "out of range" in Selection(-1, 4).problem(40)


def test_parse_param():
    assert parse_param(7, "AC") == "ac"
    assert parse_param(2, "ccw") == "ccw"
    assert parse_param(1, None) is None and parse_param(1, "") is None
    assert parse_param(0, None) is None and parse_param(0, "final") is None
    assert parse_param(0, "1, -2, 0.5") == (1.0, -2.0, 0.5)
    with pytest.raises(AdviceError, match="ac/de"):
        parse_param(7, None)
    with pytest.raises(AdviceError, match="takes no parameter"):
        parse_param(8, "ac")
    with pytest.raises(AdviceError, match="goal"):
        parse_param(0, "1,2")
    with pytest.raises(AdviceError, match="unknown"):
        parse_param(42, None)


def test_load_latest_execution(dataset_path, run_ids, h):
    with Dataset.open(dataset_path, create=False) as ds:
        assert latest_execution_id(ds) == run_ids["exec"]
        ex = Advising(ds).load()
        assert ex.run_id == run_ids["exec"] and len(ex) == h.N_EXEC
        np.testing.assert_allclose(ex.points.actions, h.exec_actions())
        with pytest.raises(AdviceError, match="no run"):
            Advising(ds).load(999)


def test_no_execution_is_a_clear_error(tmp_path):
    with Dataset.open(tmp_path / "empty.db") as ds, pytest.raises(AdviceError, match="no complete execution"):
        Advising(ds).load()


def test_preview_op7_ac_is_the_ramp_and_writes_nothing(dataset_path, run_ids, h):
    before = h.file_hash(dataset_path)
    with Dataset.open(dataset_path, create=False) as ds:
        adv = Advising(ds, sigma_inv=h.SIGMA_INV)
        ex = adv.load()
        v0 = ds.version
        pv = adv.preview(ex, 7, "ac", Selection(10, 20))
        np.testing.assert_allclose(pv.after_actions[:, 0], h.exec_actions()[10:20, 0] * RAMP)
        np.testing.assert_allclose(pv.after_actions[:, 1], -0.1)
        np.testing.assert_allclose(pv.before_actions, h.exec_actions()[10:20])
        np.testing.assert_array_equal(pv.after_observations, pv.before_observations)
        # the policy preview is D + these points under the current sigma_inv
        z, a, _ = ds.training_set()
        want = LWLPolicy(np.vstack([z, pv.after_observations]), np.vstack([a, pv.after_actions]),
                         h.SIGMA_INV).predict_batch(pv.after_observations)
        np.testing.assert_allclose(pv.policy_after, want)
        np.testing.assert_allclose(pv.policy_now, LWLPolicy(z, a, h.SIGMA_INV).predict_batch(pv.after_observations))
        assert pv.summary()["n_points"] == 10 and ds.version == v0
    assert h.file_hash(dataset_path) == before


def test_commit_and_undo(dataset_path, run_ids, h):
    with Dataset.open(dataset_path, create=False) as ds:
        adv = Advising(ds, advisor="ana", sigma_inv=h.SIGMA_INV)
        ex = adv.load()
        n0 = len(ds.training_set()[0])
        a1 = adv.commit(ex, 7, "ac", Selection(10, 20))
        a2 = adv.commit(ex, 8, None, Selection(35, 40))
        z, a, g = ds.training_set()
        assert len(z) == n0 + 15
        pts = ds.advice_points(a1)
        np.testing.assert_array_equal(pts["source_idx"], np.arange(10, 20))
        np.testing.assert_allclose(pts["actions"][:, 0], h.exec_actions()[10:20, 0] * RAMP)
        rec = ds.advice(a1)
        assert (rec.op_number, rec.parameter, rec.seg_start, rec.seg_end, rec.advisor) == (7, "ac", 10, 20, "ana")
        assert [r.id for r in adv.history(ex.run_id)] == [a1, a2]
        adv.undo(a1)
        assert len(ds.training_set()[0]) == n0 + 5
        assert -a1 not in set(ds.training_set()[2].tolist())
        with pytest.raises(AdviceError, match="already retracted"):
            adv.undo(a1)
        assert [d.kind for d in adv.decisions] == ["advice", "advice", "undo"]


def test_op0_reset_goal_default_and_text(dataset_path, h):
    with Dataset.open(dataset_path, create=False) as ds:
        adv = Advising(ds, sigma_inv=h.SIGMA_INV)
        ex = adv.load()
        aid = adv.commit(ex, 0, None, Selection(0, 40))
        assert ds.advice(aid).parameter == list(ex.final_pose)
        np.testing.assert_allclose(ds.advice_points(aid)["observations"],
                                   observe_batch(ex.points.poses, ex.final_pose))
        pv = adv.preview(ex, 0, "1.0,-0.5,0.3", Selection(0, 5))
        np.testing.assert_allclose(pv.after_observations, observe_batch(ex.points.poses[:5], (1.0, -0.5, 0.3)))
        np.testing.assert_allclose(pv.after_actions, pv.before_actions)


@pytest.mark.parametrize("sel, words", [(Selection(5, 5), "empty"), (Selection(20, 10), "reversed"),
                                         (Selection(30, 41), "out of range"), (Selection(-2, 3), "out of range")])
def test_invalid_selection_changes_nothing(dataset_path, sel, words, h):
    before = h.file_hash(dataset_path)
    with Dataset.open(dataset_path, create=False) as ds:
        adv = Advising(ds, sigma_inv=h.SIGMA_INV)
        ex = adv.load()
        v0 = ds.version
        for call in (adv.preview, adv.commit):
            with pytest.raises(AdviceError, match=words):
                call(ex, 7, "ac", sel)
        with pytest.raises(AdviceError, match="ac/de"):
            adv.commit(ex, 7, "fast", Selection(0, 10))
        assert ds.version == v0 and ds.advice_list() == []
    assert h.file_hash(dataset_path) == before


def test_leave_as_is_writes_nothing(dataset_path, h):
    before = h.file_hash(dataset_path)
    with Dataset.open(dataset_path, create=False) as ds:
        adv = Advising(ds)
        d = adv.leave_as_is(adv.load())
        assert d.kind == "leave" and ds.advice_list() == []
    assert h.file_hash(dataset_path) == before


def test_tunes_sigma_once_when_not_given(dataset_path):
    with Dataset.open(dataset_path, create=False) as ds:
        adv = Advising(ds)
        s = adv.current_sigma_inv()
        assert s is not None and s.shape == (3,) and np.all(s > 0)
        assert adv.current_policy() is adv.current_policy()
