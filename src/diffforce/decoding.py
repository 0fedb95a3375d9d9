"""Records decoded from what a user wrote (a config, a scenario file, an identification result):
msgspec's conversion with its errors turned into one line that names the key path, the value found
there and the rule. A bottom-floor module: the scenario reader and the study configs share it."""
import re

import msgspec

from diffforce.errors import ConfigError


def decode(cfg: dict, kind: type, hints: dict[str, str] | None = None):
    """`cfg` as `kind`; ConfigError naming the key path, the value found there and the rule (with
    hints[suffix] added where the key path ends in suffix, e.g. the values allowed)."""
    try:
        return msgspec.convert(cfg, kind)
    except RecursionError:
        raise ConfigError("config: values nest too deeply (tables or lists within each other beyond Python's "
                          "recursion limit)") from None
    except msgspec.ValidationError as err:
        message = str(err)
        rule, _, path = message.partition(" - at `")
        if not path:
            raise ConfigError(f"config: {message}") from None
        got = re.search(r"got `(\w+)`", rule)
        found = _find(cfg, path.rstrip("`").removeprefix("$"), got[1] if got else None)
        if found is None:
            raise ConfigError(f"config: {rule} at `{path}") from None
        where, value = found[0].lstrip("."), found[1]
        if rule.startswith(("Object contains unknown field", "Object missing required field")):
            raise ConfigError(f"config: [{where}]: {rule}") from None
        for suffix, hint in (hints or {}).items():
            if where.endswith(suffix):
                rule += f"; {hint}"
        raise ConfigError(f"config: key {where} = {value!r}: {rule}") from None


def _find(node, path: str, type_name: str | None, where: str = ""):
    """(key path, value) at a msgspec error path such as `.loss.terms[0].kind`; msgspec writes a
    table's keys as `[...]`: those are found as the first key whose value fits the error (the type
    it names), so the message can name it."""
    if not path:
        python_name = {"array": "list", "object": "dict", "null": "NoneType"}.get(type_name, type_name)
        return (where, node) if type_name is None or type(node).__name__ == python_name else None
    if path.startswith("[...]") and isinstance(node, dict):
        for key, value in node.items():
            hit = _find(value, path[5:], type_name, f"{where}.{key}")
            if hit:
                return hit
        return None
    m = re.match(r"\.([^.\[]+)|\[(\d+)\]", path)
    if not m:
        return None
    try:
        child = node[m[1]] if m[1] else node[int(m[2])]
    except (KeyError, IndexError, TypeError):
        return None
    step = f".{m[1]}" if m[1] else f"[{m[2]}]"
    return _find(child, path[m.end():], type_name, where + step)
