"""What the operator is told after a recorder ``~/start`` or ``~/stop`` (no ROS).

The HMI may send a start or stop twice when the first reply did not come (a reply the server
dropped, see ``HmiNode._send``). The recorder answers a repeated request with the state it
is in, so a repeated start that hears "already recording to X" means the first start took
effect, and a repeated stop that hears "not recording" means the first stop did.
"""
from __future__ import annotations

__all__ = ['recorder_answer']

_ALREADY = 'already recording to '
_IDLE = 'not recording'


def recorder_answer(verb: str, success: bool, message: str,
                    resent: bool) -> tuple[bool, str]:
    """Return ``(ok, message)`` for the operator from the recorder's Trigger reply.

    Parameters
    ----------
    verb : str
        ``'start'`` or ``'stop'``.
    success, message : bool, str
        The recorder's ``std_srvs/Trigger`` response.
    resent : bool
        The reply answers the second sending of the request (the first got no reply).
    """
    if verb not in ('start', 'stop'):
        raise ValueError(f"verb must be 'start' or 'stop', not {verb!r}")
    if success or not resent:
        return success, message
    if verb == 'start' and message.startswith(_ALREADY):
        return True, (f'recording to {message[len(_ALREADY):]} (the first reply was lost; '
                      'the repeated start found the recorder recording)')
    if verb == 'stop' and message == _IDLE:
        return True, ('stopped (the first reply was lost; the repeated stop found the '
                      'recorder idle)')
    return success, message
