"""Editing runs after the fact, never silently: discard, restore, relabel, keep.

A base of :class:`aopi_hw.store.dataset.Dataset` (kept apart so each module stays readable),
over :class:`~aopi_hw.store.runs.RunStore`, whose status change and provenance record
(``_set_status``, ``_change``) it uses.
Every change updates the run's row and adds a :class:`~aopi_hw.store.records.RunChange`
to ``run_changes`` (who, when, why, old and new value) in the same durable transaction;
nothing is ever deleted. A refused change (already discarded, nothing to change, still
recording) is refused before anything is written.
"""

from __future__ import annotations

from aopi_hw.errors import DatasetError
from aopi_hw.store.ending import KEEPABLE_STATUSES, EndReason, RunStatus
from aopi_hw.store.records import RUN_KINDS, TEACHERS, RunChange, RunKind, Teacher
from aopi_hw.store.runs import RunStore


class RunEdits(RunStore):
    """The run-editing methods of :class:`~aopi_hw.store.dataset.Dataset`."""

    def run_changes(self, run_id: int | None = None) -> list[RunChange]:
        """The provenance records (of one run), oldest first."""
        sql, args = "SELECT * FROM run_changes", []
        if run_id is not None:
            sql, args = sql + " WHERE run_id = ?", [run_id]
        return [RunChange(*r) for r in self._c.execute(sql + " ORDER BY id", args)]

    @staticmethod
    def _who(who: str) -> str:
        if not isinstance(who, str) or not who.strip():
            raise DatasetError(f"who must be a non-empty name, got {who!r}")
        return who.strip()

    def discard(self, run_id: int, *, who: str, reason: str = "") -> RunChange:
        """Take a run out of D (it stays listed, with its points); :meth:`restore` undoes it."""
        info = self.run(run_id)
        who = self._who(who)
        if info.status == RunStatus.RECORDING:
            raise DatasetError(f"run {run_id} is still recording; discard it once it has ended")
        if info.status == RunStatus.DISCARDED:
            last = self._last_discard(run_id)
            by = f" by {last.who} at {last.created_utc}" if last else " by its teacher"
            raise DatasetError(f"run {run_id} is already discarded{by}")
        self._set_status(run_id, info.status, RunStatus.DISCARDED, action="discard", who=who,
                         reason=reason)
        return self.run_changes(run_id)[-1]

    def _last_discard(self, run_id: int) -> RunChange | None:
        """The discard in force (the latest discard not followed by a restore), if any."""
        last = None
        for ch in self.run_changes(run_id):
            if ch.field == "status" and ch.action == "discard":
                last = ch
            elif ch.field == "status" and ch.action == "restore":
                last = None
        return last

    def restore(self, run_id: int, *, who: str, reason: str = "") -> RunChange:
        """Undo a discard: the run gets back the status it had (a run its teacher discarded
        while recording, `source_done:discard`, is restored as complete)."""
        info = self.run(run_id)
        who = self._who(who)
        if info.status != RunStatus.DISCARDED:
            raise DatasetError(f"run {run_id} is not discarded (status {info.status}): "
                               "nothing to undo")
        last = self._last_discard(run_id)
        if last is not None and last.old_value in set(RunStatus):
            old = last.old_value
        elif info.end_reason == EndReason.SOURCE_DONE.value and info.end_detail == "discard":
            old = RunStatus.COMPLETE
        else:
            raise DatasetError(f"run {run_id} was discarded when it was recorded; there is no "
                               "earlier status to go back to")
        self._set_status(run_id, RunStatus.DISCARDED, old, action="restore", who=who, reason=reason)
        return self.run_changes(run_id)[-1]

    def relabel(self, run_id: int, *, who: str, reason: str = "", kind: RunKind | None = None,
                teacher: Teacher | None = None, kept: bool | None = None) -> list[RunChange]:
        """Change a run's ``kind``, ``teacher`` or ``kept`` flag (an aborted, safety-stopped or
        interrupted demonstration the user keeps in D), one provenance record per change;
        all or nothing. Refuses a change that changes nothing."""
        info = self.run(run_id)
        who = self._who(who)
        if info.status == RunStatus.RECORDING:
            raise DatasetError(f"run {run_id} is still recording; relabel it once it has ended")
        if kind is not None and kind not in RUN_KINDS:
            raise DatasetError(f"run kind must be one of {RUN_KINDS}, got {kind!r}")
        if teacher is not None and teacher not in TEACHERS:
            raise DatasetError(f"teacher must be one of {TEACHERS}, got {teacher!r}")
        if kept and info.status not in KEEPABLE_STATUSES:
            raise DatasetError(
                f"run {run_id} is {info.status}: only an {', '.join(KEEPABLE_STATUSES[:-1])} or "
                f"{KEEPABLE_STATUSES[-1]} run can be kept in D"
                + (" (undo the discard: aopi discard --undo)"
                   if info.status == RunStatus.DISCARDED else ""))
        kept_new = None if kept is None else int(kept)
        changes = [(f, old, new) for f, old, new in (("kind", info.kind, kind),
                                                     ("teacher", info.teacher, teacher),
                                                     ("kept", int(info.kept), kept_new))
                   if new is not None and new != old]
        if not changes:
            raise DatasetError(f"nothing to change: run {run_id} is already {info.kind}, "
                               f"teacher {info.teacher}{', kept' if info.kept else ''}")
        with self._write(durable=True) as con:
            ids = []
            for field, old, new in changes:
                # the field names are the fixed ones above, never the caller's text
                con.execute(f"UPDATE runs SET {field} = ? WHERE id = ?", (new, run_id))
                action = "relabel" if field != "kept" else ("keep" if new else "unkeep")
                ids.append(self._change(con, run_id, action, field, old, new, who, reason))
        return [c for c in self.run_changes(run_id) if c.id in ids]
