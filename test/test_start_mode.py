"""``tse up`` says in its ready line how the controller starts and how to switch it to AUTO."""
from __future__ import annotations

import re
import signal
import subprocess
import sys

from std_srvs.srv import SetBool

from tse_bringup.middleware import middleware_env


def test_ready_line_states_the_start_mode_and_the_working_enable_command(domain_id,
                                                                         test_node):
    proc = subprocess.Popen(
        [sys.executable, '-m', 'tse_bringup.cli', 'up', 'closed_loop_mpc', '--namespace',
         'line7/tse', '--no-sim-time', '--without', 'extruder_sim', '--without', 'ewma_filter',
         '--without', 'recorder'],
        env=middleware_env(domain_id=domain_id), stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT, text=True, start_new_session=True)
    seen = []
    try:
        for line in proc.stdout:
            seen.append(line)
            if 'ready in' in line or 'exited with code' in line:
                break
        ready = seen[-1]
        command = ('ros2 service call /line7/tse/mpc/enable std_srvs/srv/SetBool '
                   '"{data: true}"')
        assert 'controller mpc starts in MANUAL; enable AUTO: ' + command in ready, ready
        service = re.search(r'service call (\S+) std_srvs/srv/SetBool', ready).group(1)
        # the named service answers (no measurements yet, so it stays in MANUAL and says why)
        response = test_node.call(SetBool, service, SetBool.Request(data=True), 30.0)
        assert response.message
        proc.send_signal(signal.SIGTERM)
        proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0
