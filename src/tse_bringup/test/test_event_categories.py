"""Which ``events`` records are the simulator's timing reports."""
from tse_bringup.event_categories import TIMING, is_timing


def test_only_records_marked_timing_are_timing():
    assert TIMING == 'timing'
    assert is_timing({'kind': 'pacing_stall', 'category': 'timing'})
    assert not is_timing({'kind': 'pacing_stall'})             # unmarked: listed as before
    assert not is_timing({'kind': 'drive_fault', 'category': 'process'})
    assert not is_timing({})
