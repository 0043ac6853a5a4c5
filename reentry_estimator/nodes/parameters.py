"""ROS parameters declared from the package's params files, validated by the core.

A node declares exactly the parameters its readers read (found by running them once over the
defaults in a :class:`~reentry_estimator.core.params.Schema`), each with its own descriptor:
the description and unit from the comment beside it in ``config/*.yaml``, the rule the reader
enforces, a FloatingPointRange / IntegerRange where it has a bound, and read-only where it is
fixed at start-up. So ``ros2 param describe`` tells the truth, the files stay the one list of
parameters and defaults (for ``--params-file`` and the offline CLI alike), and the core's readers
stay the one place where a rule is written. Types are checked by those readers (which name the
parameter and the value), not by rclpy: an integer where a float is expected is accepted, and
stored as the float it stands for (``ros2 param set ... relative_sigma 1`` leaves a double).
"""

import difflib

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.exceptions import InvalidParameterValueException
from rclpy.parameter import Parameter

from ..core.params import ParameterError, Schema, comments, load_params
from ..share import config_dir

# Parameters every rclpy node has (or that rclpy reads from a params file for it).
RCLPY_PARAMETERS = ("use_sim_time", "start_type_description_service", "qos_overrides")


def description(comment, rule):
    text = comment or ""
    if rule:
        text = f"{text} [{rule}]" if text else f"[{rule}]"
    return text


def descriptor(name, field, comment, read_only):
    d = ParameterDescriptor(name=name, description=description(comment, field["rule"]),
                            dynamic_typing=True, read_only=read_only)
    low, high = field["low"], field["high"]
    if field["kind"] == "float" and low is not None:
        d.floating_point_range = [FloatingPointRange(from_value=float(low),
                                                     to_value=float("inf") if high is None else float(high))]
    elif field["kind"] == "integer" and low is not None:
        d.integer_range = [IntegerRange(from_value=int(low), to_value=2 ** 63 - 1 if high is None else int(high))]
    return d


def declare_from_files(node, files, read, owned, read_only=()):
    """Declare what ``read(params)`` reads of ``files`` (names in config/); returns the values in force.

    ``owned``: the namespaces (prefixes) this node owns: a parameter given to it there that it
    does not read is a ParameterError naming the nearest valid one (a params file shared with
    other nodes may hold theirs, which are left alone). ``read_only``: names, or ``True`` for all,
    fixed at start-up.
    """
    paths = [config_dir() / name for name in files]
    defaults = load_params(*paths)
    given = getattr(node, "_parameter_overrides", {})
    # The readers run once over the values the node will have (defaults under what it was given):
    # what they read is what it declares, and a bad value is refused here already.
    schema = Schema({**defaults, **{n: given[n].value for n in defaults if n in given}})
    read(schema)
    notes = {}
    for path in paths:
        notes.update(comments(path))
    names = [n for n in defaults if n in schema.fields]
    unknown = sorted(n for n in set(given) - set(names)
                     if n.startswith(tuple(owned)) and not n.startswith(RCLPY_PARAMETERS))
    if unknown:
        hints = [f"'{n}'" + (f" (did you mean '{m[0]}'?)" if (m := difflib.get_close_matches(n, names, 1)) else "")
                 for n in unknown]
        raise ParameterError(f"unknown parameter(s): {', '.join(hints)}")
    for name in names:
        section = name.rsplit(".", 1)[0]
        comment = notes.get(name) or notes.get(section)
        fixed = read_only is True or name in read_only
        try:
            node.declare_parameter(name, defaults[name], descriptor(name, schema.fields[name], comment, fixed))
        except InvalidParameterValueException as error:
            raise ParameterError(f"parameter '{name}': {error}") from None
    floats = {n for n in names if schema.fields[n]["kind"] == "float"}
    node.add_pre_set_parameters_callback(lambda params: [as_double(p) if p.name in floats else p for p in params])
    return values(node, names)


def as_double(parameter):
    """An integer given for a float parameter, as that float (its type stays double)."""
    if parameter.type_ == Parameter.Type.INTEGER:
        return Parameter(parameter.name, Parameter.Type.DOUBLE, float(parameter.value))
    return parameter


def values(node, names):
    return {name: node.get_parameter(name).value for name in names}


def validating_callback(current, validate, on_accept):
    """An on-set-parameters callback: the proposed set must pass ``validate`` as a whole.

    Parameters this node does not own (rclpy's own, such as use_sim_time) pass through.
    """
    def callback(params):
        mine = {p.name: p.value for p in params if p.name in current()}
        if not mine:
            return SetParametersResult(successful=True)
        proposed = dict(current())
        proposed.update(mine)
        try:
            validate(proposed)
        except (ParameterError, ValueError) as error:
            return SetParametersResult(successful=False, reason=str(error))
        on_accept(proposed)
        return SetParametersResult(successful=True)
    return callback
