"""orchestrator.calls.wait_result: the one wait of the trial runner, the clearing rounds
and the real cell's judge."""

from __future__ import annotations

import pytest

from orchestrator.calls import CallError, DoneCall, wait_result


class _Call:
    def __init__(self, wait: object) -> None:
        self.name, self.started, self.finished = "arm.MoveJ", 0.0, None
        self._wait, self.cancelled = wait, False

    def wait(self, timeout: float) -> bool:
        if isinstance(self._wait, BaseException):
            raise self._wait
        return bool(self._wait)

    def result(self) -> str:
        return "done"

    def cancel(self) -> None:
        self.cancelled = True


def test_the_result_of_a_call_that_finishes_in_time() -> None:
    c = _Call(True)
    assert wait_result(c, 1.0) == "done" and not c.cancelled
    assert wait_result(DoneCall("x", 3), 0.0) == 3


def test_a_call_not_finished_in_time_is_cancelled_and_deadline_exceeded() -> None:
    c = _Call(False)
    with pytest.raises(CallError) as ei:
        wait_result(c, 0.5)
    assert ei.value.code == "DEADLINE_EXCEEDED" and "0.5 s" in ei.value.message
    assert c.cancelled


def test_ctrl_c_while_waiting_cancels_the_call_before_it_propagates() -> None:
    c = _Call(KeyboardInterrupt())
    with pytest.raises(KeyboardInterrupt):
        wait_result(c, 1.0)
    assert c.cancelled
