"""The advising model without any UI: one code path for the Textual app and the scripted CLI.

An advisor looks at one *execution* (a run of the policy), picks a segment of its points, an
advice-operator of the paper's Fig. 3 and its parameter, previews the corrected points and
what the re-derived policy would then do there, and commits (Fig. 2, lines 09-20)::

    with Dataset.open("D.db") as ds:
        advising = Advising(ds, advisor="ana")
        ex = advising.load()                       # the latest complete execution
        sel = Selection.parse("120:150")           # half-open, like Python slices
        pv = advising.preview(ex, 7, "ac", sel)    # nothing is written
        advice_id = advising.commit(ex, 7, "ac", sel)
        advising.undo(advice_id)

Invalid choices (an empty, reversed or out-of-range selection, an unknown operator, a missing
or wrong parameter, a malformed goal) raise :class:`AdviceError` (an
:class:`~aopi_hw.errors.OperatorError`, so also a ``ValueError``) with a message meant for the
advisor, and the dataset is not touched.

Preview of the re-derived policy: D' = the current training set + the synthesised points,
and the policy over D' with the *current* Sigma^-1, evaluated at the corrected observations.
Both policies, the current one and D''s, come from :mod:`aopi_hw.learning.derive`, the
derivation every command uses (the same tuning, bounds and out-of-support rule), so the
"policy there" of a preview is the policy that drove the run.

"Leave as is" records nothing: the schema has no place for a no-advice decision (run meta is
written only when a run begins), and an execution without advice adds nothing to D, which is
exactly the paper's meaning. :meth:`Advising.leave_as_is` notes it in the session's history
(and says so truthfully when advice on the run is already in D).

Committing is idempotent: the same operator, parameter and segment on the same run, while
an earlier record of it is in force, is refused (:class:`~aopi_hw.errors.DuplicateAdviceError`,
an :class:`AdviceError` here) with a message naming that record: pressing ``c`` twice, or
repeating a scripted command, adds nothing.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, TypeAlias

import numpy as np

from aopi_hw.errors import DatasetError, InvalidGoalError, OperatorError
from aopi_hw.learning.derive import derive_from
from aopi_hw.learning.observation import Goal, check_workspace, parse_goal
from aopi_hw.learning.operators import (
    DEFAULT_LIMITS,
    OperatorSpec,
    Segment,
    apply,
    get,
)
from aopi_hw.learning.policy import LWLPolicy
from aopi_hw.store.dataset import AdviceRecord, Dataset, RunInfo, RunPoints
from aopi_hw.store.ending import RunStatus
from rmp_can.limits import MotionLimits

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

__all__ = [
    "AdviceError",
    "Advising",
    "Decision",
    "Execution",
    "Preview",
    "PreviewRequest",
    "PreviewResult",
    "Selection",
    "compute_preview",
    "describe_advice",
    "latest_execution_id",
    "parse_param",
    "resolve_operator",
]

log = logging.getLogger(__name__)

#: An operator's parameter as given (see :func:`parse_param`): the text an advisor typed,
#: a goal's 3 numbers, or None.
ParamInput: TypeAlias = "Goal | ArrayLike | None"
#: An operator's parsed parameter: a choice (``"cw"``, ``"ac"`` ...), a goal (m, m, rad)
#: for operator 0, or None.
Param: TypeAlias = "str | tuple[float, float, float] | None"


class AdviceError(OperatorError):
    """The advisor's choice cannot be applied (selection, operator, parameter, run).

    Raised before anything is written; the message says what to change.
    """


# ----------------------------------------------------------------------------- selection
@dataclass(frozen=True)
class Selection:
    """Points ``start:end`` of a run, half-open (``start`` included, ``end`` excluded)."""

    start: int
    end: int

    @classmethod
    def parse(cls, text: str) -> Selection:
        """``"120:150"`` -> Selection(120, 150). Raises :class:`AdviceError` if malformed."""
        if not isinstance(text, str) or text.count(":") != 1:
            raise AdviceError("a segment is written START:END (half-open, e.g. 120:150), "
                              f"got {text!r}")
        a, b = (p.strip() for p in text.split(":"))
        try:
            return cls(int(a), int(b))
        except ValueError:
            raise AdviceError(
                f"segment START and END must be whole numbers, got {text!r}") from None

    def __len__(self) -> int:
        return max(0, self.end - self.start)

    def __str__(self) -> str:
        return f"{self.start}:{self.end}"

    def problem(self, n_points: int) -> str | None:
        """Why this selection is invalid for a run of ``n_points`` points, or None if valid."""
        s, e = self.start, self.end
        if s < 0 or e < 0 or s > n_points or e > n_points:
            return (f"segment {s}:{e} is out of range: this run has {n_points} points "
                    f"(valid start:end within 0:{n_points})")
        if s == e:
            return f"segment {s}:{e} is empty: move the end marker past the start marker"
        if s > e:
            return f"segment {s}:{e} is reversed: the start marker must come before the end marker"
        return None

    def check(self, n_points: int) -> Selection:
        """Self if valid for ``n_points`` points, else :class:`AdviceError`."""
        msg = self.problem(n_points)
        if msg is not None:
            raise AdviceError(msg)
        return self


# ----------------------------------------------------------------------------- operators
def resolve_operator(op: OperatorSpec | int | str) -> OperatorSpec:
    """The operator for a spec, number (``7``, ``"7"``) or name; :class:`AdviceError` if unknown."""
    if isinstance(op, OperatorSpec):
        return op
    try:
        return get(op)
    except OperatorError as exc:
        raise AdviceError(str(exc)) from exc


def parse_param(op: OperatorSpec | int | str, text: ParamInput) -> Param:
    """The operator's parameter from what an advisor typed (or a value already parsed).

    - choice operators (2, 4, 7): one of their choices (``cw``/``ccw``, ``less``/``more``,
      ``ac``/``de``), case-insensitive; required;
    - operator 0 (reset goal): ``None`` / ``""`` / ``"final"`` for the execution's final pose,
      ``"x,y,theta"`` text (m, m, rad), or 3 numbers; returns a (3,) tuple or None;
    - other operators take no parameter (``None`` or ``""``).
    """
    spec = resolve_operator(op)
    if spec.number == 0 and spec.choices is None:
        if text is None or (isinstance(text, str) and text.strip().lower() in ("", "final")):
            return None
        try:
            g = check_workspace(parse_goal(text) if isinstance(text, str) else Goal.from_any(text))
        except (InvalidGoalError, ValueError, TypeError) as exc:
            raise AdviceError(
                f"operator 0 (reset goal) needs a goal x,y,theta (m, m, rad): {exc}") from exc
        return (g.x_m, g.y_m, g.theta_rad)
    if spec.choices is not None:
        if not isinstance(text, str) or text.strip().lower() not in spec.choices:
            raise AdviceError(f"operator {spec.number} ({spec.description}) needs a parameter, "
                              f"one of {'/'.join(spec.choices)}; got {text!r}")
        return text.strip().lower()
    if text is None or (isinstance(text, str) and not text.strip()):
        return None
    raise AdviceError(
        f"operator {spec.number} ({spec.description}) takes no parameter, got {text!r}")


# ----------------------------------------------------------------------------- executions
@dataclass(frozen=True, eq=False)
class Execution:
    """One run loaded for advice: its record, its points and the whole run as a Segment."""

    info: RunInfo
    points: RunPoints
    segment: Segment

    @property
    def run_id(self) -> int:
        return self.info.id

    def __len__(self) -> int:
        return len(self.segment)

    @property
    def final_pose(self) -> tuple[float, float, float]:
        """The last recorded pose (m, m, rad): operator 0's default goal."""
        p = self.segment.poses[-1]
        return (float(p[0]), float(p[1]), float(p[2]))

    def time_at(self, idx: int) -> float:
        """t_s of point ``idx`` clamped into the run (s since the run's start)."""
        i = min(max(int(idx), 0), len(self) - 1)
        return float(self.points.t_s[i])


def latest_execution_id(dataset: Dataset) -> int:
    """The id of the latest complete execution run (:class:`AdviceError` if there is none)."""
    runs = [r for r in dataset.runs(kind="execution", status=RunStatus.COMPLETE) if r.n_points > 0]
    if not runs:
        raise AdviceError(f"{dataset.path} holds no complete execution with points yet: "
                          "execute the policy first (aopi run or aopi practice)")
    return runs[-1].id


# ----------------------------------------------------------------------------- preview
@dataclass(frozen=True, eq=False)
class Preview:
    """What committing this advice would add, and what the policy would then do there.

    Arrays have one row per selected point: ``before_actions`` / ``after_actions`` (n, 2)
    [v_mps, w_radps] as executed and as corrected; ``before_observations`` /
    ``after_observations`` (n, 3); ``policy_now`` (n, 2) the current policy at the corrected
    observations and ``policy_after`` (n, 2) the policy re-derived with this advice added
    (None when D is empty). ``segment_out`` holds the synthesised points.
    """

    run_id: int
    op: OperatorSpec
    param: Param
    selection: Selection
    source_idx: np.ndarray
    times_s: np.ndarray
    before_observations: np.ndarray
    after_observations: np.ndarray
    before_actions: np.ndarray
    after_actions: np.ndarray
    policy_now: np.ndarray | None
    policy_after: np.ndarray | None
    segment_out: Segment
    dataset_version: int
    sigma_inv: np.ndarray | None = None

    def summary(self) -> dict[str, object]:
        """Means over the segment, JSON-able (what the CLI prints)."""
        def mean(a: np.ndarray | None, k: int) -> float | None:
            return None if a is None else round(float(np.mean(a[:, k])), 6)

        return {
            "run_id": self.run_id, "op": self.op.number, "op_name": self.op.name,
            "param": list(self.param) if isinstance(self.param, tuple) else self.param,
            "segment": str(self.selection), "n_points": len(self.selection),
            "t_s": [round(float(self.times_s[0]), 4), round(float(self.times_s[-1]), 4)],
            "mean_v_mps": {"before": mean(self.before_actions, 0),
                           "after": mean(self.after_actions, 0),
                           "policy_now": mean(self.policy_now, 0),
                           "policy_after": mean(self.policy_after, 0)},
            "mean_w_radps": {"before": mean(self.before_actions, 1),
                             "after": mean(self.after_actions, 1),
                             "policy_now": mean(self.policy_now, 1),
                             "policy_after": mean(self.policy_after, 1)},
            "observations_changed": bool(not np.array_equal(self.before_observations,
                                                            self.after_observations)),
        }


@dataclass(frozen=True, eq=False)
class PreviewRequest:
    """Everything a preview needs, read from the dataset (in the dataset's thread): the
    corrected points and D. :func:`compute_preview` turns it into a :class:`Preview` with no
    dataset access, so the advising app runs that part in a worker thread."""

    run_id: int
    op: OperatorSpec
    param: Param
    selection: Selection
    before: Segment
    out: Segment
    train: tuple[np.ndarray, np.ndarray, np.ndarray] | None   # None: without the policy
    sigma_inv: np.ndarray | None                               # None: tune on D
    policy: LWLPolicy | None                                   # the current D's, if cached
    dataset_version: int


@dataclass(frozen=True, eq=False)
class PreviewResult:
    """A computed preview and the policy of the current D it used (for the next request)."""

    preview: Preview
    policy: LWLPolicy | None


def compute_preview(req: PreviewRequest,
                    cancelled: Callable[[], bool] | None = None) -> PreviewResult:
    """The preview of ``req``: pure numpy, no dataset (safe in any thread). ``cancelled()``
    is asked between the expensive steps; when it says True the result is None-filled."""
    now = after = None
    policy = req.policy
    sigma = req.sigma_inv
    if req.train is not None and len(req.train[0]):
        z, a, g = req.train
        if policy is None:
            policy = derive_from(z, a, g, sigma_inv=sigma).policy
        sigma = policy.sigma_inv
        now = policy.predict_batch(req.out.observations)
        if not (cancelled is not None and cancelled()):
            # D' = D + the corrected points, with the Sigma^-1 of D (advice never moves it)
            derived = derive_from(np.vstack([z, req.out.observations]),
                                  np.vstack([a, req.out.actions]),
                                  np.concatenate([g, np.full(len(req.out.actions), -1)]),
                                  sigma_inv=sigma).policy
            after = derived.predict_batch(req.out.observations)
        else:
            now = None
    b, o, sel = req.before, req.out, req.selection
    pv = Preview(
        run_id=req.run_id, op=req.op, param=req.param, selection=sel,
        source_idx=np.arange(sel.start, sel.end), times_s=np.array(b.times),
        before_observations=np.array(b.observations), after_observations=np.array(o.observations),
        before_actions=np.array(b.actions), after_actions=np.array(o.actions),
        policy_now=now, policy_after=after, segment_out=o, dataset_version=req.dataset_version,
        sigma_inv=None if sigma is None else np.asarray(sigma, dtype=float))
    return PreviewResult(pv, policy)


@dataclass(frozen=True)
class Decision:
    """One entry of a session's history: advice committed or undone, or "leave as is"."""

    kind: str  # "advice", "undo", "leave"
    run_id: int
    advice_id: int | None = None
    text: str = ""


@dataclass
class Advising:
    """Advice on the executions of one dataset (the model behind app and CLI).

    ``sigma_inv``: Sigma^-1 for the preview's re-derived policy; None tunes it once from the
    dataset by cross-validation (:func:`aopi_hw.learning.derive.derive_policy`) on first need.
    ``limits``: the velocity limits the operators clip to. ``advisor``: who gives the advice.
    """

    dataset: Dataset
    advisor: str = "advisor"
    sigma_inv: Sequence[float] | None = None
    limits: MotionLimits = DEFAULT_LIMITS
    decisions: list[Decision] = field(default_factory=list)
    _policy: LWLPolicy | None = field(default=None, init=False, repr=False)
    _policy_version: int | None = field(default=None, init=False, repr=False)
    _train: tuple[int, tuple[np.ndarray, np.ndarray, np.ndarray]] | None = field(
        default=None, init=False, repr=False)

    # ------------------------------------------------------------------ loading
    def load(self, run_id: int | None = None) -> Execution:
        """The execution ``run_id`` (default: the latest complete execution) with its points."""
        rid = latest_execution_id(self.dataset) if run_id is None else int(run_id)
        try:
            info = self.dataset.run(rid)
        except DatasetError as exc:
            raise AdviceError(str(exc)) from exc
        if info.status == RunStatus.RECORDING:
            raise AdviceError(f"run {rid} is still recording; advise it once it has ended")
        if info.n_points == 0:
            raise AdviceError(f"run {rid} has no points to advise")
        if info.kind != "execution":
            log.info("run %d is a %s, not a policy execution", rid, info.kind)
        return Execution(info, self.dataset.points(rid), self.dataset.run_segment(rid))

    # ------------------------------------------------------------------ the policy
    def training_set(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """D as (Z, A, groups), read again only when the dataset's version changes."""
        version = self.dataset.version
        if self._train is None or self._train[0] != version:
            self._train = (version, self.dataset.training_set())
        return self._train[1]

    def current_sigma_inv(self) -> np.ndarray | None:
        """The Sigma^-1 previews use (tuned on first call if not given); None if D is empty."""
        if self.sigma_inv is None:
            z, a, g = self.training_set()
            if len(z) == 0:
                return None
            self.sigma_inv = tuple(float(s) for s in derive_from(z, a, g).policy.sigma_inv)
        return np.asarray(self.sigma_inv, dtype=float)

    def current_policy(self) -> LWLPolicy | None:
        """The policy of the dataset's current D (rebuilt when the dataset changes)."""
        s = self.current_sigma_inv()
        if s is None:
            return None
        if self._policy is None or self._policy_version != self.dataset.version:
            z, a, g = self.training_set()
            self._policy = derive_from(z, a, g, sigma_inv=s).policy
            self._policy_version = self.dataset.version
        return self._policy

    # ------------------------------------------------------------------ advice
    def synthesise(self, execution: Execution, op: OperatorSpec | int | str, param: ParamInput,
                   selection: Selection) -> tuple[OperatorSpec, Param, Segment]:
        """Validate the choice and apply the operator: (spec, parsed param, corrected points)."""
        spec = resolve_operator(op)
        value = parse_param(spec, param)
        if not isinstance(selection, Selection):
            raise AdviceError(f"selection must be a Selection, got {type(selection).__name__}")
        selection.check(len(execution))
        if spec.number == 0 and value is None:
            value = execution.final_pose  # stored explicitly so the record says where
        try:
            out = apply(spec, execution.segment, selection.start, selection.end, value, self.limits)
        except OperatorError as exc:
            raise AdviceError(str(exc)) from exc
        return spec, value, out

    def preview(self, execution: Execution, op: OperatorSpec | int | str, param: ParamInput,
                selection: Selection, *, with_policy: bool = True) -> Preview:
        """What committing would add and what the re-derived policy would do (writes nothing).

        ``with_policy=False`` skips the policy (no tuning): ``policy_now``/``policy_after`` None.
        """
        result = compute_preview(self.preview_request(execution, op, param, selection,
                                                      with_policy=with_policy))
        self.adopt(result)
        return result.preview

    def preview_request(self, execution: Execution, op: OperatorSpec | int | str,
                        param: ParamInput, selection: Selection, *,
                        with_policy: bool = True) -> PreviewRequest:
        """The dataset part of :meth:`preview` (validation, the corrected points, D): call it
        in the dataset's thread, then :func:`compute_preview` anywhere."""
        spec, value, out = self.synthesise(execution, op, param, selection)
        before = execution.segment.slice(selection.start, selection.end)
        version = self.dataset.version
        train = self.training_set() if with_policy else None
        policy = self._policy if (self._policy is not None and self._policy_version == version
                                  and self.sigma_inv is not None) else None
        sigma = None if self.sigma_inv is None else np.asarray(self.sigma_inv, dtype=float)
        return PreviewRequest(execution.run_id, spec, value, selection, before, out, train,
                              sigma, policy, version)

    def adopt(self, result: PreviewResult) -> None:
        """Keep what a computed preview tuned and built, for the next previews."""
        pv = result.preview
        if self.sigma_inv is None and pv.sigma_inv is not None:
            self.sigma_inv = tuple(float(x) for x in pv.sigma_inv)
        if result.policy is not None and pv.dataset_version == self.dataset.version:
            self._policy, self._policy_version = result.policy, pv.dataset_version

    def commit(self, execution: Execution, op: OperatorSpec | int | str, param: ParamInput,
               selection: Selection) -> int:
        """Record the advice and its synthesised points in one transaction; the advice id."""
        spec, value, out = self.synthesise(execution, op, param, selection)
        stored = list(value) if isinstance(value, tuple) else value
        try:
            advice_id = self.dataset.add_advice(execution.run_id, spec, stored, selection.start,
                                                selection.end, out, self.advisor)
        except DatasetError as exc:
            raise AdviceError(str(exc)) from exc
        self.decisions.append(Decision(
            "advice", execution.run_id, advice_id,
            f"{spec.number} {spec.name} {_param_text(value)} on {selection}"))
        log.info("advice %d: op %d %s on run %d %s", advice_id, spec.number, value,
                 execution.run_id, selection)
        return advice_id

    def undo(self, advice_id: int) -> AdviceRecord:
        """Retract advice ``advice_id`` (its points leave D); the retracted record."""
        try:
            self.dataset.undo_advice(int(advice_id))
            rec = self.dataset.advice(int(advice_id))
        except DatasetError as exc:
            raise AdviceError(str(exc)) from exc
        self.decisions.append(Decision("undo", rec.run_id, rec.id, f"undid advice {rec.id}"))
        return rec

    def leave_as_is(self, execution: Execution) -> Decision:
        """The advisor finds nothing (more) to correct: nothing is written (see the module
        doc). The decision's text says what D holds of this run."""
        rid = execution.run_id
        active = self.dataset.advice_list(rid, include_retracted=False)
        if active:
            ids = ", ".join(f"#{a.id}" for a in active)
            text = (f"run {rid} left as is: no further advice; its {len(active)} advice "
                    f"record(s) ({ids}) stay in D")
        else:
            text = f"run {rid} left as is (nothing added to D)"
        d = Decision("leave", rid, None, text)
        self.decisions.append(d)
        return d

    def history(self, run_id: int | None = None) -> list[AdviceRecord]:
        """Advice records (of one run, retracted ones included), by id."""
        return self.dataset.advice_list(run_id)


def _param_text(value: object) -> str:
    if value is None:
        return "-"
    if isinstance(value, (tuple, list)):
        return "goal (" + ", ".join(f"{float(v):.2f}" for v in value) + ")"
    return str(value)


def describe_advice(rec: AdviceRecord) -> str:
    """One line for an advice record: id, operator, parameter, segment, state."""
    state = "undone" if rec.retracted else "in D"
    return (f"#{rec.id} run {rec.run_id} op {rec.op_number} {rec.op_name} "
            f"{_param_text(rec.parameter)} on {rec.seg_start}:{rec.seg_end} "
            f"({rec.seg_end - rec.seg_start} pts, {state})")
