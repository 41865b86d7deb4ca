"""`~/change_state` by transition id, answered the way rclcpp answers it.

Nav2's lifecycle_manager asks for transitions by id (`Transition.TRANSITION_ACTIVATE`, ...). rclpy 7.1.6's
LifecycleNode passes an id straight to its state machine, which raises `RCLError: Transition is not
registered` for one the current state does not offer: the request gets no reply and the error ends the
executor at its next wait. rclcpp checks the id against the current state's transitions and answers
`success=false`; `guard_transition_ids` makes the node do the same. A label is already checked by rclpy.
"""

from __future__ import annotations

from lifecycle_msgs.srv import ChangeState
from rclpy.lifecycle import LifecycleNode


def available_transition_ids(node: LifecycleNode) -> set[int]:
    """Ids of the transitions the node's current state offers (what `~/get_available_transitions` lists)."""
    return {description[0] for description in node._state_machine.available_transitions}


def guard_transition_ids(node: LifecycleNode) -> None:
    """Answer a `~/change_state` request whose id the current state does not offer with `success=false`."""
    service = node._service_change_state  # rclpy keeps the bound handler here; the service itself is not replaceable
    handle = service.callback

    def guarded(request: ChangeState.Request, response: ChangeState.Response) -> ChangeState.Response:
        transition = request.transition
        if not transition.label and transition.id not in available_transition_ids(node):
            state = node._state_machine.current_state[1]
            node.get_logger().warning(f"change_state refused: transition id {transition.id} is not available in "
                                      f"state '{state}' (available: {sorted(available_transition_ids(node))})")
            response.success = False
            return response
        return handle(request, response)

    service.callback = guarded
