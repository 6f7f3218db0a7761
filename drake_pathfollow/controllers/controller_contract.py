"""MakeController's contract on a controller's ports (diagram.MakeController), checked
at build: a port of the wrong size or kind is named there, with the controller's class,
instead of in Drake's Connect ("Mismatched vector sizes" of systems the user never
named)."""

from pydrake.systems.framework import PortDataType

from drake_pathfollow.controllers.path_controller import ERROR_NAMES, PathController


def _ControllerPorts(controller: PathController):
    """(accessor, "input"/"output", size the contract needs or None for an abstract
    port, what the size is) of every port the builder connects."""
    errors = f"len(ERROR_NAMES): {', '.join(ERROR_NAMES)}"
    ports = [("get_desired_path_input_port", "input", None, "the DesiredPath"),
             ("get_X_WE_measured_input_port", "input", None, "a RigidTransform"),
             ("get_sbar_c_input_port", "input", 1, "the foot point s̄_c"),
             ("get_p_DC_W_input_port", "input", 3, "p_DC_W"),
             ("get_V_WE_desired_output_port", "output", 6, "[ω; v] of E in W"),
             ("get_errors_output_port", "output", len(ERROR_NAMES), errors),
             ("get_speed_command_output_port", "output", 1, "the commanded speed"),
             ("get_finished_output_port", "output", 1, "the finished flag")]
    if controller.has_hold_input_port():
        ports.append(("get_hold_input_port", "input", 1, "the station's hold"))
    return ports


def CheckControllerPorts(controller: PathController) -> None:
    """The ports of ``controller`` as MakeController's contract has them: each accessor
    returns a port of the controller itself, vector-valued of the size the builder's
    connections need (abstract where they carry a path or a pose). Raises TypeError (a
    port of another kind or system) or ValueError (a wrong size) naming the controller's
    class, the port and both sizes, at build: Drake's Connect would say "Mismatched
    vector sizes" of systems the user never named."""
    name = type(controller).__name__
    for accessor, direction, size, what in _ControllerPorts(controller):
        port = getattr(controller, accessor)()
        where = (f"{name}.{accessor}() (the {direction} port "
                 f"'{getattr(port, 'get_name', lambda: '?')()}')")
        if port.get_system() is not controller:
            raise TypeError(f"make_controller's {where} is a port of "
                            f"'{port.get_system().get_name()}', not of the controller")
        abstract = port.get_data_type() == PortDataType.kAbstractValued
        if size is None:
            if not abstract:
                raise TypeError(f"make_controller's {where} must be abstract-valued "
                                f"({what}, MakeController's contract), it is a vector of "
                                f"size {port.size()}")
            continue
        if abstract:
            raise TypeError(f"make_controller's {where} must be a vector of size {size} "
                            f"({what}), it is abstract-valued")
        if port.size() != size:
            raise ValueError(f"make_controller's {where} has size {port.size()}, "
                             f"MakeController's contract needs {size} ({what})")
