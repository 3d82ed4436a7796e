"""A nested mapping (a config or scenario as loaded from YAML) with one value changed or
removed at a dotted path: the bad-value cases of tests/test_config.py and test_scenario.py."""
import copy


def with_value(data: dict, path: str, value) -> dict:
    """A deep copy of ``data`` with ``path`` ("a.b.c") set to ``value`` (KeyError: removed)."""
    d = copy.deepcopy(data)
    node = d
    keys = path.split(".")
    for k in keys[:-1]:
        node = node[k]
    if value is KeyError:
        del node[keys[-1]]
    else:
        node[keys[-1]] = value
    return d
