"""The ``active`` input of the chain's systems: while a real arm is first brought to the
start pose, the joint move's references are sent and the path chain idles (the
CommandSelector's ``path_selected``), to be started afresh at the path."""


def IsActive(port, context) -> bool:
    """Whether a system with the optional ``active`` input ``port`` runs in ``context``:
    always when the port is not connected, else while it is > 0.5."""
    return not port.HasValue(context) or port.Eval(context)[0] > 0.5
