"""The operator's answer after a recorder start or stop, first or repeated sending."""
import pytest

from tse_hmi.recorder_answer import recorder_answer


def test_a_first_reply_is_passed_through_as_it_came():
    assert recorder_answer('start', True, 'recording to /b/x', False) == (
        True, 'recording to /b/x')
    assert recorder_answer('start', False, 'already recording to /b/x', False) == (
        False, 'already recording to /b/x')
    assert recorder_answer('stop', False, 'not recording', False) == (False, 'not recording')


def test_a_repeated_start_that_finds_the_recorder_recording_means_the_first_took_effect():
    ok, msg = recorder_answer('start', False, 'already recording to /b/x', True)
    assert ok and msg.startswith('recording to /b/x ') and 'first reply was lost' in msg


def test_a_repeated_stop_that_finds_the_recorder_idle_means_the_first_took_effect():
    ok, msg = recorder_answer('stop', False, 'not recording', True)
    assert ok and msg.startswith('stopped ') and 'first reply was lost' in msg


def test_other_refusals_of_a_repeated_request_stay_refusals():
    assert recorder_answer('start', False, 'cannot start recording: disk full', True) == (
        False, 'cannot start recording: disk full')
    assert recorder_answer('stop', False, 'already recording to /b/x', True) == (
        False, 'already recording to /b/x')
    assert recorder_answer('start', False, 'not recording', True)[0] is False


def test_an_unknown_verb_is_refused():
    with pytest.raises(ValueError, match="'start' or 'stop'"):
        recorder_answer('pause', True, '', False)
