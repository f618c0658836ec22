"""The lifecycle state a node reports equals rcl's, through every transition and error."""

import pytest
import rclpy
from rclpy.lifecycle import TransitionCallbackReturn
from rosgraph import overrides

from terrain_som.ros.nodes.planner_node import PlannerNode

pytestmark = pytest.mark.ros


def rcl_state(node) -> str:
    # the oracle: rclpy's own state machine (no public accessor in rclpy 7.1)
    return node._state_machine.current_state[1]


def test_lifecycle_state_follows_rcl_through_transitions_failures_and_errors():
    context = rclpy.Context()
    rclpy.init(context=context)
    node = PlannerNode(context=context, parameter_overrides=overrides({'autostart': False}))
    try:
        assert node.lifecycle_state == rcl_state(node) == 'unconfigured'
        for step, label in (
            (node.trigger_configure, 'inactive'),
            (node.trigger_activate, 'active'),
            (node.trigger_deactivate, 'inactive'),
            (node.trigger_cleanup, 'unconfigured'),
            (node.trigger_configure, 'inactive'),
        ):
            step()
            assert node.lifecycle_state == rcl_state(node) == label
        # a teardown that raises: rcl goes through errorprocessing back to unconfigured
        node.teardown = lambda: 1 / 0
        node.trigger_cleanup()
        assert node.lifecycle_state == rcl_state(node) == 'unconfigured'
        # a configure that fails (setup raises) stays unconfigured
        node.setup = lambda: 1 / 0
        node.teardown = lambda: None
        assert node.trigger_configure() == TransitionCallbackReturn.FAILURE
        assert node.lifecycle_state == rcl_state(node) == 'unconfigured'
        node.shutdown()
        assert node.lifecycle_state == rcl_state(node) == 'finalized'
    finally:
        node.destroy_node()
        rclpy.shutdown(context=context)
