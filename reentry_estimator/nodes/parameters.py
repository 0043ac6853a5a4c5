"""ROS parameters declared from the core's parameter table, validated by the core.

A node declares exactly the parameters its readers read (found by running them once over the
defaults in a :class:`~reentry_estimator.core.params.Schema`), each with its own descriptor made
from its row of :data:`~reentry_estimator.core.parameters.TABLE`: the unit and description, the
rule, a FloatingPointRange / IntegerRange where it has a bound, and read-only where the table (or a
node that takes no change at runtime) fixes it at start-up. So ``ros2 param describe`` tells the
truth, and ``config/*.yaml`` (written from the same table) are the params files for
``--params-file`` and the offline CLI alike. Types are checked by the core's readers (which name
the parameter and the value), not by rclpy: an integer where a float is expected is accepted, and
stored as the float it stands for (``ros2 param set ... relative_sigma 1`` leaves a double).

The values a node was given (``--params-file``, ``-p``, ``parameter_overrides``) are read through
the public API: the node is made with ``automatically_declare_parameters_from_overrides=True``, so
each given value is a declared parameter when :func:`declare_from_files` runs, which takes it,
undeclares it, and declares the node's own with their descriptors (rclpy applies the given value
again); what belongs to other nodes is left undeclared.
"""

import difflib

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.exceptions import InvalidParameterValueException
from rclpy.parameter import Parameter

from ..core.parameters import FILES, SECTIONS, Spec
from ..core.params import ParameterError, Schema, specs_of

# Parameters every rclpy node has (or that rclpy reads from a params file for it).
RCLPY_PARAMETERS = ("use_sim_time", "start_type_description_service", "qos_overrides")


def description(comment, rule):
    text = comment or ""
    if rule:
        text = f"{text} [{rule}]" if text else f"[{rule}]"
    return text


def descriptor(spec: Spec, read_only: bool) -> ParameterDescriptor:
    """The ROS descriptor of a row of the table."""
    kind, low, high, rule = spec.rule.describe()
    comment = spec.note or SECTIONS.get(spec.name.rsplit(".", 1)[0])
    d = ParameterDescriptor(
        name=spec.name, description=description(comment, rule), dynamic_typing=True, read_only=read_only
    )
    if kind == "float" and low is not None:
        d.floating_point_range = [
            FloatingPointRange(from_value=float(low), to_value=float("inf") if high is None else float(high))
        ]
    elif kind == "integer" and low is not None:
        d.integer_range = [IntegerRange(from_value=int(low), to_value=2**63 - 1 if high is None else int(high))]
    return d


def declare_from_files(node, files, read, owned, read_only=True):
    """Declare what ``read(params)`` reads of the table's parameters of ``files`` (names in config/);
    returns the values in force.

    ``node`` must have been made with ``automatically_declare_parameters_from_overrides=True``.
    ``owned``: the namespaces (prefixes) this node owns: a parameter given to it there that it
    does not read is a ParameterError naming the nearest valid one (a params file shared with
    other nodes may hold theirs, which are left alone). ``read_only``: True fixes every parameter
    at start-up; False only those the table marks read-only.
    """
    specs = {s.name: s for name in files for s in specs_of(FILES[name])}
    given = {}
    for name in node.list_parameters([], 0).names:
        if not name.startswith(RCLPY_PARAMETERS):
            given[name] = node.get_parameter(name).value
            node.undeclare_parameter(name)
    # The readers run once over the values the node will have (defaults under what it was given):
    # what they read is what it declares, and a bad value is refused here already.
    schema = Schema({**{n: s.default for n, s in specs.items()}, **{n: given[n] for n in specs if n in given}})
    read(schema)
    names = [n for n in specs if n in schema.fields]
    unknown = sorted(n for n in set(given) - set(names) if n.startswith(tuple(owned)))
    if unknown:
        hints = [
            f"'{n}'" + (f" (did you mean '{m[0]}'?)" if (m := difflib.get_close_matches(n, names, 1)) else "")
            for n in unknown
        ]
        raise ParameterError(f"unknown parameter(s): {', '.join(hints)}")
    for name in names:
        spec = specs[name]
        try:
            node.declare_parameter(name, spec.default, descriptor(spec, read_only or spec.read_only))
        except InvalidParameterValueException as error:
            raise ParameterError(f"parameter '{name}': {error}") from None
    floats = {n for n in names if specs[n].rule.describe()[0] == "float"}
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
