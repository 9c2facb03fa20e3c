graph: two_publishers
description: Two test publishers (launcher tests).
namespace: tse
nodes:
  - name: pub_a
    module: tse_bringup.testing.publisher_node
    parameters: {topics: [a/value], rate_hz: 20.0}
    wait_for_topics: [a/value]
  - name: pub_b
    module: tse_bringup.testing.publisher_node
    parameters: {topics: [b/value], rate_hz: 20.0}
    wait_for_topics: [b/value]
