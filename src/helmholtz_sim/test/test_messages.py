"""The simulated lab's service answer: a std_srvs/Trigger response that never raises."""

from __future__ import annotations

from std_srvs.srv import Trigger

from helmholtz_sim.messages import answer_trigger


def test_a_trigger_is_answered_with_the_action_s_outcome():
    response = Trigger.Response()
    assert answer_trigger('start', lambda: (True, 'publishing 10 readings'), response) is response
    assert (response.success, response.message) == (True, 'publishing 10 readings')
    answer_trigger('start', lambda: (False, 'already started'), response)
    assert (response.success, response.message) == (False, 'already started')


def test_an_action_that_raises_is_a_failed_answer_not_an_exception():
    def broken() -> tuple[bool, str]:
        raise RuntimeError('no schedule')

    response = answer_trigger('restart', broken, Trigger.Response())
    assert (response.success, response.message) == (False, 'restart failed: no schedule')
