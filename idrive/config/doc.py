"""The config reference, generated from the pydantic models: ``idrive config schema`` (JSON Schema)
and ``idrive config schema --markdown`` (``docs/config.md``; a test regenerates it and compares).

The ranges live on the models, where they are enforced; this module only reads them back, so the
reference cannot drift from what ``config check`` does. Backend settings (``devices.X.settings``)
come from each registered backend's own ``Settings`` model: in the JSON Schema they are attached to
their device with ``if backend == ...`` / ``then settings: ...`` (skipped when a protocol simulator
supplies the endpoint), so an editor that reads JSON Schema for TOML checks them as well.
"""

from __future__ import annotations

import json
from typing import Any

from pydantic import BaseModel
from pydantic.json_schema import models_json_schema

from hal.errors import BackendNotFound
from hal.registry import available, backend_class
from idrive.config import DEVICES, AppConfig

SCHEMA_ID = "https://github.com/idrive/idrive/docs/config.schema.json"
DOC_PATH = "docs/config.md"


def backends() -> dict[str, dict[str, type[BaseModel]]]:
    """kind -> backend name -> its Settings model, for every backend that imports here."""
    out: dict[str, dict[str, type[BaseModel]]] = {}
    for kind in dict.fromkeys(DEVICES.values()):
        for name in available(kind):
            try:
                out.setdefault(kind, {})[name] = backend_class(kind, name).Settings
            except BackendNotFound:
                continue  # a backend whose dependencies are missing here: not documented by this tree
    return out


def _settings_def(kind: str, name: str) -> str:
    return f"settings.{kind}.{name}"


def json_schema() -> dict[str, Any]:
    """JSON Schema (2020-12) of the whole config file, backend settings included."""
    found = backends()
    models: list[tuple[type[BaseModel], Any]] = [(AppConfig, "validation")]
    models += [(m, "validation") for per in found.values() for m in per.values()]
    keys, schema = models_json_schema(models, ref_template="#/$defs/{model}")
    defs: dict[str, Any] = schema["$defs"]
    for kind, per in found.items():
        for name, model in per.items():
            ref = keys[(model, "validation")]["$ref"]
            defs[_settings_def(kind, name)] = {"$ref": ref}
    devices = defs["DevicesConfig"]["properties"]
    for dev, kind in DEVICES.items():
        rules: list[Any] = [{"$ref": "#/$defs/DeviceConfig"}]
        for name in found.get(kind, {}):
            cond: dict[str, Any] = {"properties": {"backend": {"const": name}}, "not": {"required": ["simulator"]}}
            if name != "sim":  # an absent backend is "sim"
                cond["required"] = ["backend"]
            rules.append({"if": cond, "then": {"properties": {"settings": {
                "$ref": f"#/$defs/{_settings_def(kind, name)}"}}}})
        defs[f"device.{dev}"] = {"allOf": rules}
        devices[dev] = {"$ref": f"#/$defs/device.{dev}"}
    top = defs.pop("AppConfig")
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", "$id": SCHEMA_ID,
            **top, "title": "idrive config", "$defs": dict(sorted(defs.items()))}


# ---- markdown -----------------------------------------------------------------------------------
def _resolve(schema: dict[str, Any], node: dict[str, Any]) -> dict[str, Any]:
    while "$ref" in node:
        node = schema["$defs"][node["$ref"].rsplit("/", 1)[1]]
    return node


def _ref_name(node: dict[str, Any]) -> str | None:
    if "$ref" in node:
        return str(node["$ref"]).rsplit("/", 1)[1]
    return None


def _type(p: dict[str, Any]) -> str:
    if "anyOf" in p:
        parts = [_type(x) for x in p["anyOf"] if x.get("type") != "null"]
        optional = any(x.get("type") == "null" for x in p["anyOf"])
        return " or ".join(parts) + (" (optional)" if optional else "")
    if "enum" in p:
        return "one of " + ", ".join(f"`{json.dumps(v)}`" for v in p["enum"])
    if "const" in p:
        return f"`{json.dumps(p['const'])}`"
    if "$ref" in p:
        return "table"
    t = p.get("type")
    if t == "object" and isinstance(p.get("additionalProperties"), dict):
        keys = "number" if "propertyNames" in p else "string"
        return f"table: {keys} = {_type(p['additionalProperties'])}"
    return {"number": "float", "integer": "int", "string": "string", "boolean": "bool",
            "object": "table", "array": "array"}.get(str(t), str(t))


def _num(v: float, octal: bool = False) -> str:
    if octal and isinstance(v, int):
        return f"0o{v:o}"
    if isinstance(v, float) and v.is_integer() and abs(v) < 1e15:
        return str(int(v))
    return repr(v)


def _range(p: dict[str, Any], octal: bool = False) -> str:
    if "anyOf" in p:
        return "; ".join(r for r in (_range(x, octal) for x in p["anyOf"]) if r)
    low = (f"> {_num(p['exclusiveMinimum'], octal)}" if "exclusiveMinimum" in p
           else f"≥ {_num(p['minimum'], octal)}" if "minimum" in p else "")
    high = (f"< {_num(p['exclusiveMaximum'], octal)}" if "exclusiveMaximum" in p
            else f"≤ {_num(p['maximum'], octal)}" if "maximum" in p else "")
    text = ", ".join(x for x in (low, high) if x)
    if "minLength" in p:
        text = ", ".join(x for x in (text, f"at least {p['minLength']} character(s)") if x)
    return text


def _default(key: str, p: dict[str, Any]) -> str:
    if "default" not in p:
        return "required" if p.get("_required") else ""
    v = p["default"]
    if isinstance(v, dict):
        return "" if v else "{}"
    if key.endswith("_mode") and isinstance(v, int):
        return f"`0o{v:o}`"
    return f"`{json.dumps(v)}`"


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def _table(schema: dict[str, Any], model: dict[str, Any], path: str, out: list[str],
           nested: list[tuple[str, dict[str, Any]]]) -> None:
    required = set(model.get("required", []))
    out += ["| key | type | default | range | description |", "| --- | --- | --- | --- | --- |"]
    for key, prop in model.get("properties", {}).items():
        sub = _ref_name(prop)
        desc = prop.get("description", "")
        if sub is not None and "properties" in _resolve(schema, prop):
            nested.append((f"{path}.{key}", _resolve(schema, prop)))
            desc = (desc + " " if desc else "") + f"(see `[{path}.{key}]`)"
        p = dict(prop, _required=key in required)
        out.append(f"| `{key}` | {_cell(_type(prop))} | {_cell(_default(key, p))} "
                   f"| {_cell(_range(prop, key.endswith('_mode')))} "
                   f"| {_cell(desc)} |")


def _section(schema: dict[str, Any], path: str, model: dict[str, Any], out: list[str], level: int = 2) -> None:
    out += ["", f"{'#' * level} `[{path}]`", ""]
    if model.get("description"):
        out += [" ".join(model["description"].split()), ""]
    nested: list[tuple[str, dict[str, Any]]] = []
    _table(schema, model, path, out, nested)
    for sub_path, sub in nested:
        _section(schema, sub_path, sub, out, min(level + 1, 4))


def markdown() -> str:
    """``docs/config.md``: every key of the config file with its type, default, range and meaning."""
    schema = json_schema()
    out = ["# Configuration reference", "",
           "Generated from the pydantic models by `idrive config schema --markdown > docs/config.md`;",
           "`tests/test_config_doc.py` regenerates it and fails when it differs. `idrive config schema`",
           "prints the same as JSON Schema. Every number must be finite and inside its range; a value of",
           "the wrong type (`\"60\"` for a number) is an error, not converted; an unknown key is an error.",
           "`idrive config check FILE` validates a file (exit 2 with every error and its field);",
           "`--strict` also opens the serial ports, CAN channels, sockets and `log_dir` it names (exit 4",
           "if one is missing).",
           "",
           "A config that drives real hardware anywhere must give every `[devices.X]` with its `backend`",
           "(`backend = \"sim\"` for a part simulated on purpose), or set `devices.simulate_missing = true`;",
           "a device left out is otherwise refused, never silently simulated. An empty file is refused."]
    for key, prop in schema["properties"].items():
        if "anyOf" in prop:  # an optional section ([fleet]): absent unless given
            prop = next((x for x in prop["anyOf"] if "$ref" in x), prop)
        model = _resolve(schema, prop)
        if key == "devices":
            _devices(schema, model, out)
        else:
            _section(schema, key, model, out)
    return "\n".join(out) + "\n"


def _devices(schema: dict[str, Any], model: dict[str, Any], out: list[str]) -> None:
    out += ["", "## `[devices]`", "", " ".join(model.get("description", "").split()), "",
            "| key | type | default | range | description |", "| --- | --- | --- | --- | --- |"]
    for key, prop in model["properties"].items():
        if key in DEVICES:
            out.append(f"| `{key}` | table | | | kind {DEVICES[key]} (see `[devices.X]`) |")
        else:
            out.append(f"| `{key}` | {_type(prop)} | {_default(key, prop)} | {_range(prop)} "
                       f"| {_cell(prop.get('description', ''))} |")
    dev = schema["$defs"]["DeviceConfig"]
    out += ["", f"## `[devices.X]`, X one of {', '.join(f'`{d}`' for d in DEVICES)}", ""]
    _table(schema, dev, "devices.X", out, [])
    for kind, per in backends().items():
        names = [d for d, k in DEVICES.items() if k == kind]
        for name in per:
            model_schema = _resolve(schema, {"$ref": f"#/$defs/{_settings_def(kind, name)}"})
            where = ", ".join(f"`{n}`" for n in names)
            out += ["", f"### `[devices.X.settings]` for `backend = \"{name}\"` ({kind}: {where})", ""]
            if model_schema.get("description"):
                out += [" ".join(model_schema["description"].split()), ""]
            nested: list[tuple[str, dict[str, Any]]] = []
            _table(schema, model_schema, "devices.X.settings", out, nested)
            for sub_path, sub in nested:
                _section(schema, sub_path, sub, out, 4)
