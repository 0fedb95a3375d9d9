"""ROS 2 parameter files in the controller_manager layout (docs/deployed.md): writing them, and
reading one back against a package's declarations, each fault one line naming the key.

    <controller name>:
      ros__parameters:
        <the package's parameters, nested by their dotted names>

A declaration is (ROS 2 type, default or None, (lo, hi) or None); the types are those of
generate_parameter_library and rclcpp: double, int, bool, string, string_array. ROS 2 does not
convert between integer and double: a double is written with its decimal point.
"""
import json
from pathlib import Path

from diffforce.errors import InputError

CHECKS = {"double": (lambda v: isinstance(v, float), "a double (with a decimal point)"),
          "int": (lambda v: isinstance(v, int) and not isinstance(v, bool), "an integer"),
          "bool": (lambda v: isinstance(v, bool), "true or false"),
          "string": (lambda v: isinstance(v, str), "a string"),
          "string_array": (lambda v: isinstance(v, list) and all(isinstance(x, str) for x in v), "a list of strings")}


def scalar(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return repr(v)  # 500.0, never 500: ROS 2 refuses an integer for a double
    if isinstance(v, str):
        return json.dumps(v)
    return "[" + ", ".join(scalar(x) for x in v) + "]"


def nest(flat: dict) -> dict:
    """{"a.b.c": v} -> {"a": {"b": {"c": v}}} (a name with '/' stays one key, as the package declares it)."""
    out: dict = {}
    for name, v in flat.items():
        node = out
        *parents, leaf = name.split(".")
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = v
    return out


def dump(doc: dict, indent: int = 0) -> list[str]:
    lines = []
    for key, v in doc.items():
        if isinstance(v, dict):
            lines += [" " * indent + f"{key}:", *dump(v, indent + 2)]
        else:
            lines.append(" " * indent + f"{key}: {scalar(v)}")
    return lines


def controller_file(header: list[str], controller: str, plugin: str, rate_hz: int, params: dict) -> str:
    """The YAML text: the controller_manager's entry (its rate, the controller's type), then the
    controller's own parameters."""
    doc = {"controller_manager": {"ros__parameters": {"update_rate": rate_hz, controller: {"type": plugin}}},
           controller: {"ros__parameters": nest(params)}}
    return "\n".join([*header, *dump(doc)]) + "\n"


def _flatten(node: dict, prefix: str = "") -> dict:
    out = {}
    for key, v in node.items():
        name = f"{prefix}{key}"
        if isinstance(v, dict):
            out.update(_flatten(v, name + "."))
        else:
            out[name] = v
    return out


def read_yaml(path: Path):
    """The YAML document at path; a one-line InputError where it cannot be read."""
    import msgspec
    try:
        return msgspec.yaml.decode(Path(path).read_bytes())
    except (OSError, msgspec.DecodeError) as err:
        raise InputError(f"{path}: not a readable YAML file ({str(err).splitlines()[0]})") from None


def read(path: str | Path, controller: str, declared: dict, required: tuple) -> dict:
    """{parameter name: value} of `controller`'s ros__parameters in the file at path, every key
    declared, of its type, within its bounds, the required ones present; InputError otherwise."""
    path = Path(path)
    doc = read_yaml(path)
    where = f"{controller}.ros__parameters"
    node = doc.get(controller) if isinstance(doc, dict) else None
    node = node.get("ros__parameters") if isinstance(node, dict) else None
    if not isinstance(node, dict):
        raise InputError(f"{path}: key {where}: missing (a mapping of the controller's parameters)")
    flat = _flatten(node)
    for key, v in flat.items():
        if key not in declared:
            raise InputError(f"{path}: key {where}.{key}: unknown; the package declares: {', '.join(declared)}")
        kind, _, bounds = declared[key]
        ok, text = CHECKS[kind]
        if not ok(v):
            raise InputError(f"{path}: key {where}.{key} = {v!r}: must be {text} ({kind})")
        if bounds is not None and not bounds[0] <= v <= bounds[1]:
            raise InputError(f"{path}: key {where}.{key} = {v!r}: outside the declared bounds [{bounds[0]:g}, {bounds[1]:g}]")
    for key in required:
        if key not in flat:
            raise InputError(f"{path}: key {where}.{key}: missing (the controller does not configure without it)")
    return flat


def out_of_bounds(params: dict, declared: dict, file: str) -> list[str]:
    """`# WARNING` lines for values outside the declared bounds (the package refuses them)."""
    notes = []
    for key, v in params.items():
        bounds = declared[key][2]
        if bounds is not None and not bounds[0] <= v <= bounds[1]:
            notes.append(f"# WARNING: {key} = {v!r} is outside the bounds [{bounds[0]:g}, {bounds[1]:g}] declared in "
                         f"{file}: the controller refuses to load it")
    return notes
