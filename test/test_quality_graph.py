"""Issue 12 on the full graph: simulator with material and lab, soft sensor, MI controller.

Separate processes over loopback DDS at 25x real time (the MPC stays in MANUAL: N and F hold,
the blend is the only mover). The operator feeds the 30 % grade, the soft sensor warms up and
reads it, the MI controller goes to AUTO bumplessly, refuses a set-point the blend cannot reach
with the reason and sends nothing for it, and plays a grade change to the 70 % grade: every
blend command it sends stays inside the bounds and the rate limit, and the true die MI gets
there.
"""
from __future__ import annotations

import math

import numpy as np
from std_msgs.msg import Float64, String
from std_srvs.srv import SetBool

from tse_bringup.graph_description import GraphDescription
from tse_bringup.launcher import GraphLauncher
from tse_bringup.lab_result import (BLEND_COMMAND_TOPIC, BLEND_TOPIC, MELT_INDEX_TOPIC,
                                    QUALITY_STATUS_TOPIC, SOFT_SENSOR_STATUS_TOPIC,
                                    TRUE_MELT_INDEX_TOPIC)

NS = '/tse'
RTF = 25.0
RATE = 0.02          # the MI controller's default blend rate, fraction/s
TS = 2.0             # its sample time, s


def test_soft_sensor_reads_the_grade_and_the_mi_controller_changes_it(domain_id, test_node):
    graph = GraphDescription.load('closed_loop_quality').with_overrides(
        {'extruder_sim': {'real_time_factor': RTF, 'seed': 3}}, without=('recorder',))
    lines: list[str] = []
    launcher = GraphLauncher(graph, domain_id=domain_id, use_sim_time=True,
                             log_sink=lines.append)
    tn = test_node
    mi = tn.subscribe(Float64, f'{NS}/{MELT_INDEX_TOPIC}')
    mi_true = tn.subscribe(Float64, f'{NS}/{TRUE_MELT_INDEX_TOPIC}')
    soft_status = tn.subscribe(String, f'{NS}/{SOFT_SENSOR_STATUS_TOPIC}')
    q_status = tn.subscribe(String, f'{NS}/{QUALITY_STATUS_TOPIC}')
    blend = tn.subscribe(Float64, f'{NS}/{BLEND_TOPIC}')
    blend_cmd = tn.subscribe(Float64, f'{NS}/{BLEND_COMMAND_TOPIC}')
    operator = tn.node.create_publisher(Float64, f'{NS}/{BLEND_COMMAND_TOPIC}', 10)
    try:
        launcher.start()
        launcher.wait_ready(90.0)
        # a volatile message sent before discovery matched the simulator's reader is lost
        def sim_matched() -> bool:
            readers = tn.node.get_subscriptions_info_by_topic(f'{NS}/{BLEND_COMMAND_TOPIC}')
            return (any(i.node_name == 'extruder_sim' for i in readers)
                    and operator.get_subscription_count() >= len(readers))
        tn.wait_until(sim_matched, 30.0, what='the simulator subscribed to the blend command')
        operator.publish(Float64(data=0.3))
        tn.wait_until(lambda: blend and abs(blend[-1].data - 0.3) < 0.02, 30.0,
                      what='the feeders on the 30 % grade')
        # the extruder fills with the grade; the soft sensor warms up (300 s of sim time)
        tn.wait_until(lambda: soft_status and soft_status[-1].data == 'ok'
                      and mi_true and abs(mi_true[-1].data - 1.83) < 0.02, 90.0,
                      what='soft sensor ok on the 30 % grade')
        tn.spin(1.0)
        assert abs(mi[-1].data - 1.83) / 1.83 < 0.10, (mi[-1].data, lines[-20:])
        manual_cmds = len(blend_cmd)           # the operator's own command only
        res = tn.call(SetBool, f'{NS}/quality_controller/enable', SetBool.Request(data=True))
        assert res.success, res.message
        tn.wait_until(lambda: len(blend_cmd) > manual_cmds, 30.0, what='first AUTO command')
        first = blend_cmd[manual_cmds].data
        assert abs(first - blend[-1].data) <= RATE * TS + 0.01, (first, blend[-1].data)
        # a set-point the blend cannot reach: refused with the reason, nothing changes
        out = tn.set_parameters(f'{NS}/quality_controller', {'setpoint.melt_index': 8.0})
        assert not out[0].successful and 'reach' in out[0].reason, out[0].reason
        assert tn.get_parameters(f'{NS}/quality_controller',
                                 ['setpoint.melt_index'])[0] == 1.83
        k = len(blend_cmd)
        out = tn.set_parameters(f'{NS}/quality_controller', {'setpoint.melt_index': 3.21})
        assert out[0].successful, out[0].reason
        tn.wait_until(lambda: mi_true and abs(mi_true[-1].data - 3.21) / 3.21 < 0.05, 120.0,
                      what='the true die MI in the 70 % grade band')
        sent = np.array([m.data for m in blend_cmd[k:]])
        assert sent.size > 10 and np.all(np.isfinite(sent))
        assert sent.min() >= 0.0 and sent.max() <= 1.0
        # consecutive commands are one controller sample apart at most one rate step
        assert np.max(np.abs(np.diff(sent))) <= RATE * TS + 1e-9, np.max(np.abs(np.diff(sent)))
        assert any(s.data.startswith('transition') for s in q_status), \
            sorted({s.data.split(':')[0] for s in q_status})
        assert not math.isnan(mi[-1].data)
    finally:
        launcher.stop()
        operator.destroy()
