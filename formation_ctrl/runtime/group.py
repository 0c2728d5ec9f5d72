"""Followers of one process that step one batched controller together (ROS-free).

Same numbers as one controller per follower (the batch is the same math, vectorized), at a
fraction of the cost: the way to run dozens of followers on few cores.
"""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np

from formation_ctrl.params import ParameterError
from formation_ctrl.runtime.follower import FollowerRuntime, StepInputs, StepOutput
from formation_ctrl.schemes.contract import RowUpdateUnsupported


class RuntimeGroup:
    """:class:`FollowerRuntime` members stepping one batched controller of their scheme.

    Every member steps on the same stamp, with the same reference poses (taken once for the
    group: members with the first member's references share its validated samples, guards and
    predictors, so only the first needs to be fed them; :attr:`shared` lists them). A runtime
    parameter update goes to the member's row of the batch where the scheme supports it; where
    it does not (:class:`~formation_ctrl.schemes.contract.RowUpdateUnsupported`) the group
    rebuilds that member as a controller of its own with the new parameters, warm-started from
    its row's learned state and re-synchronised to the measured motion (as after a trip), and
    steps it beside the batch from then on (:attr:`detached`; its row goes on stepping on its
    measured pose, unused). The other members are not touched.

    Raises:
        ParameterError: the scheme has no batched controller, or the members cannot be batched.
    """

    def __init__(self, members: list[FollowerRuntime]) -> None:
        self.members = members
        scheme = members[0].scheme
        if scheme.batch_from_params is None:
            raise ParameterError(f"scheme {scheme.name!r} has no batched controller")
        self.batch = scheme.batch_from_params([m.params for m in members])
        for i, member in enumerate(members):
            member.controller = _BatchMember(self, i)
            member.owns_controller = False     # a recovery resets its row, not a new object
        self.detached: set[int] = set()        # members stepping a controller of their own
        self.shared = self._share_references()

    def update_member(self, index: int, changed: Mapping[str, Any]) -> None:
        """Runtime parameter change of member ``index``: its batch row, or (the batch cannot)
        the member rebuilt alone (raises ParameterError, nothing changed)."""
        try:
            self.batch.update_params(changed, index)
        except RowUpdateUnsupported:
            member = self.members[index]
            controller = member.scheme.controller_from_params({**member.params, **changed})
            state = self.batch.learned_state(index)
            if state:
                controller.restore_learned_state(state)
            controller.resync()
            member.controller, member.owns_controller = controller, True
            self.detached.add(index)

    def _share_references(self) -> list[int]:
        """Indices of the members (besides the first) that use the first member's references."""
        first = self.members[0]
        shared = []
        for i, member in enumerate(self.members[1:], start=1):
            if member.refs != first.refs:
                continue
            member.ref_poses, member.predictors = first.ref_poses, first.predictors
            member.ref_accepted_at = first.ref_accepted_at
            member.guards.update({r: first.guards[r] for r in first.refs})
            shared.append(i)
        return shared

    def step(self, now_ns: int) -> list[tuple[int, StepOutput]]:
        """(member index, output) of the members that produced one now (host time ns)."""
        if not any(m.pending for m in self.members):
            return []
        stamps = [m.ready_stamp() for m in self.members]
        if stamps[0] is None or any(s != stamps[0] for s in stamps):
            return []       # members wait for each other (the world sends all poses at once)
        for m in self.members:
            m.pending = False
        ns = stamps[0]
        target = self.members[0].command_target(ns, now_ns)     # one step for the whole batch
        inputs: list[StepInputs | StepOutput | None] = []
        first: StepInputs | None = None          # the first member in command builds the refs
        for m in self.members:
            taken = m.take_inputs(ns, now_ns, references=first is None, target=target)
            if first is None and isinstance(taken, StepInputs):
                first = taken
            inputs.append(taken)
        if first is None:
            # stale references: every member braked (or is still waiting to start)
            return [(i, out) for i, out in enumerate(inputs) if isinstance(out, StepOutput)]
        # a member braking on its own (its health monitor tripped), or stepping a controller
        # of its own, keeps its row stepping on its measured pose, its command unused: the
        # others stay in command
        steps = [isinstance(x, StepInputs) for x in inputs]
        live = [ok and i not in self.detached for i, ok in enumerate(steps)]
        extra = dict(first.extra)
        if "neighbors" in extra:
            extra["neighbors"] = [x.extra["neighbors"] if ok else np.zeros((0, 3))
                                  for x, ok in zip(inputs, live)]
        own = np.stack([x.own if ok else m.own[1]
                        for x, ok, m in zip(inputs, live, self.members)])
        commands = self.batch.step(first.t, first.references, own, **extra)
        statuses = self.batch.statuses()
        out = []
        for i, (m, x, ok) in enumerate(zip(self.members, inputs, live)):
            if ok:
                out.append((i, m.finish_step(ns, commands[i], statuses[i])))
            elif steps[i]:                      # detached: its own controller
                refs = first.references if x.references is None else x.references
                command = m.controller.step(x.t, refs, x.own, **x.extra)
                out.append((i, m.finish_step(ns, command, m.controller.status())))
            elif isinstance(x, StepOutput):
                out.append((i, x))
        return out


class _BatchMember:
    """A member's view of a :class:`RuntimeGroup` batch: its row's parameter updates, learned
    state and status (the :class:`~formation_ctrl.schemes.contract.Controller` protocol; the
    batch steps the rows)."""

    def __init__(self, group: RuntimeGroup, index: int) -> None:
        self.group, self.batch, self.index = group, group.batch, index

    def update_params(self, changed: Mapping[str, Any]) -> None:
        self.group.update_member(self.index, changed)

    def learned_state(self) -> dict[str, np.ndarray]:
        return self.batch.learned_state(self.index)

    def restore_learned_state(self, state: Mapping[str, np.ndarray]) -> None:
        self.batch.restore_learned_state(state, self.index)

    def status(self) -> dict[str, Any]:
        return self.batch.statuses()[self.index]

    def resync(self) -> None:
        self.batch.resync(self.index)
