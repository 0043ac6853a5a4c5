"""ROS parameters declared from the package's params files, validated by the core.

Every parameter a node has is declared with its default taken from the installed
``config/*.yaml``, so the files are the one list of parameters and defaults, for
``--params-file`` and the offline CLI alike. Types are checked by the core's readers (which
name the parameter and the value), not by rclpy, so an integer where a float is expected is
accepted and a string is refused with a clear reason.
"""

from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult

from ..core.params import ParameterError, load_params
from ..share import config_dir


def declare_from_files(node, files, read_only=False):
    """Declare every parameter of ``files`` (names in config/); returns the flat values in force."""
    defaults = load_params(*(config_dir() / name for name in files))
    descriptor = ParameterDescriptor(dynamic_typing=True, read_only=read_only)
    for name, value in defaults.items():
        node.declare_parameter(name, value, descriptor)
    unknown = sorted(set(getattr(node, "_parameter_overrides", {})) - set(defaults) - {"use_sim_time"})
    if unknown:
        node.get_logger().warning(f"ignoring unknown parameter(s): {', '.join(unknown)}")
    return values(node, defaults)


def values(node, names):
    return {name: node.get_parameter(name).value for name in names}


def validating_callback(current, validate, on_accept):
    """An on-set-parameters callback: the proposed set must pass ``validate`` as a whole."""
    def callback(params):
        proposed = dict(current())
        proposed.update({p.name: p.value for p in params})
        try:
            validate(proposed)
        except (ParameterError, ValueError) as error:
            return SetParametersResult(successful=False, reason=str(error))
        on_accept(proposed)
        return SetParametersResult(successful=True)
    return callback
