"""Two simulated extruders side by side under line1/tse and line2/tse in one domain."""
from __future__ import annotations

from rosgraph_msgs.msg import Clock
from std_msgs.msg import Float64

from tse_bringup.graph_description import GraphDescription
from tse_bringup.launcher import GraphLauncher


def test_two_lines_run_side_by_side_with_their_own_clock(domain_id, test_node):
    graph = GraphDescription.load('sim')
    lines: list[str] = []
    launchers = [GraphLauncher(graph.with_overrides(
        {'extruder_sim': {'seed': i, 'real_time_factor': 5.0}}, namespace=f'line{i}/tse'),
        domain_id=domain_id, use_sim_time=True, private_clock=True, log_sink=lines.append)
        for i in (1, 2)]
    try:
        for launcher in launchers:
            launcher.start()
        for launcher in launchers:
            launcher.wait_ready(30.0)
        speed = {i: test_node.subscribe(Float64, f'/line{i}/tse/drive/screw_speed')
                 for i in (1, 2)}
        clocks = {i: test_node.subscribe(Clock, f'/line{i}/tse/clock') for i in (1, 2)}
        shared = test_node.subscribe(Clock, '/clock')
        test_node.wait_until(lambda: all(len(speed[i]) > 5 and clocks[i] for i in (1, 2)),
                             20.0, what='both lines publishing')
        cmd = test_node.node.create_publisher(Float64, '/line1/tse/drive/screw_speed/command', 10)
        test_node.wait_until(lambda: cmd.get_subscription_count() > 0, 10.0, what='sim sub')

        def line1_moved() -> bool:
            cmd.publish(Float64(data=150.0))
            return speed[1][-1].data > 148.0

        test_node.wait_until(line1_moved, 30.0, what='line 1 speed following its command')
        assert 139.0 < speed[2][-1].data < 143.0, 'line 2 must not see line 1 commands'
        assert not shared, 'private clocks: nothing on /clock'
    finally:
        for launcher in launchers:
            launcher.close()
