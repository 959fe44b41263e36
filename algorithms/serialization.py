"""A model file that loads without unpickling code.

SB3's own ``save`` stores the policy class, schedules and spaces with
cloudpickle, so loading a file runs whatever code it names. The algorithms of
this package write instead a zip archive holding

``header.json``
    plain JSON: the file format and its version, the hyperparameters, the
    observation and action spaces (:func:`space_to_json`) and the counters.
``<name>.pth``
    one per state dict (policy, optimizer, ...), written by :func:`torch.save`
    and read back with ``torch.load(weights_only=True)``, which only rebuilds
    tensors and plain containers.

Any problem reading a file (missing, not a zip, another format, a newer
version, a truncated member) raises :class:`ModelFileError`, a ``ValueError``
whose message names the file and the problem. Readers of the header's fields
check each with :func:`json_field`, so that a missing field or one of the
wrong type is named in that message too (never a bare ``KeyError`` or
``TypeError``).
"""

from __future__ import annotations

import io
import json
import pathlib
import zipfile
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces

HEADER_NAME = "header.json"


class ModelFileError(ValueError):
    """A model file could not be read: it is missing, damaged or of another kind."""


_JSON_TYPE_NAMES = {
    bool: "a boolean",
    int: "an integer",
    float: "a number",
    str: "a string",
    list: "an array",
    dict: "an object",
    type(None): "null",
}


def json_field(data: Any, key: str, kinds: type | tuple[type, ...], where: str = "header") -> Any:
    """``data[key]``, checked to be one of the JSON types ``kinds``.

    ``bool`` is not taken for ``int`` or ``float`` (JSON's true is not 1),
    while an integer is taken for ``float``.

    Raises
    ------
    ValueError
        Naming the field ``where.key``, if ``data`` is not an object, lacks
        ``key``, or holds a value of another type there.
    """
    if not isinstance(data, dict):
        raise ValueError(f"{where} should be a JSON object, got {_json_kind(data)}")
    if key not in data:
        raise ValueError(f"{where}.{key} is missing")
    kinds = kinds if isinstance(kinds, tuple) else (kinds,)
    expected = " or ".join(_JSON_TYPE_NAMES.get(kind, kind.__name__) for kind in kinds)
    if float in kinds:
        kinds = (*kinds, int)
    value = data[key]
    if (isinstance(value, bool) and bool not in kinds) or not isinstance(value, kinds):
        shown = json.dumps(value, default=repr)
        shown = shown if len(shown) <= 80 else shown[:77] + "..."
        raise ValueError(f"{where}.{key} should be {expected}, got {_json_kind(value)} ({shown})")
    return value


def _json_kind(value: Any) -> str:
    for kind, name in _JSON_TYPE_NAMES.items():
        if isinstance(value, kind):
            return name
    return type(value).__name__


def space_to_json(space: spaces.Space) -> dict[str, Any]:
    """Describe a Box, Discrete or Dict space (nested) as JSON-compatible data."""
    if isinstance(space, spaces.Box):

        def bound(values: np.ndarray) -> Any:
            # One number when the bound is uniform, which is the usual case.
            flat = values.ravel()
            return flat[0].item() if flat.size and np.all(flat == flat[0]) else values.tolist()

        return {
            "type": "Box",
            "shape": list(space.shape),
            "dtype": str(space.dtype),
            "low": bound(space.low),
            "high": bound(space.high),
        }
    if isinstance(space, spaces.Discrete):
        return {"type": "Discrete", "n": int(space.n), "start": int(space.start)}
    if isinstance(space, spaces.Dict):
        return {"type": "Dict", "spaces": {key: space_to_json(sub) for key, sub in space.spaces.items()}}
    raise ValueError(f"cannot describe {type(space).__name__} spaces in a model file: {space}")


def space_from_json(data: dict[str, Any], where: str = "space") -> spaces.Space:
    """Inverse of :func:`space_to_json`; a ``ValueError`` naming the field for a bad description."""
    kind = json_field(data, "type", str, where)
    if kind == "Box":
        shape = json_field(data, "shape", list, where)
        if not all(isinstance(size, int) and not isinstance(size, bool) and size >= 0 for size in shape):
            raise ValueError(f"{where}.shape should be a list of sizes, got {shape!r}")
        try:
            dtype = np.dtype(json_field(data, "dtype", str, where))
            low = np.broadcast_to(np.asarray(json_field(data, "low", (float, list), where), dtype=dtype), shape)
            high = np.broadcast_to(np.asarray(json_field(data, "high", (float, list), where), dtype=dtype), shape)
        except (TypeError, ValueError) as err:
            raise ValueError(f"{where} is not a valid Box ({err})") from None
        return spaces.Box(low=low, high=high, shape=tuple(shape), dtype=dtype)
    if kind == "Discrete":
        n, start = json_field(data, "n", int, where), json_field(data, "start", int, where)
        if n < 1:
            raise ValueError(f"{where}.n should be >= 1, got {n}")
        return spaces.Discrete(n, start=start)
    if kind == "Dict":
        subs = json_field(data, "spaces", dict, where)
        return spaces.Dict({key: space_from_json(sub, f"{where}.{key}") for key, sub in subs.items()})
    raise ValueError(f"{where}.type {kind!r} is not a known space type")


def _zip_path(path: str | pathlib.Path) -> pathlib.Path:
    path = pathlib.Path(path)
    # Like SB3: a name without a suffix gets ".zip".
    return path if path.suffix else path.with_suffix(".zip")


def write_model_file(
    path: str | pathlib.Path, header: dict[str, Any], state_dicts: dict[str, dict[str, Any]]
) -> pathlib.Path:
    """Write ``header`` (JSON) and ``state_dicts`` to the zip archive ``path``.

    Returns the path written (``.zip`` is appended to a name without suffix).
    Raises ``ValueError`` if the header is not plain JSON.
    """
    path = _zip_path(path)
    try:
        header_text = json.dumps(header, indent=2, sort_keys=True)
    except (TypeError, ValueError) as err:
        raise ValueError(f"the model header holds a value that cannot be saved as JSON: {err}") from None
    path.parent.mkdir(parents=True, exist_ok=True)
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as archive:
        archive.writestr(HEADER_NAME, header_text)
        for name, state in state_dicts.items():
            buffer = io.BytesIO()
            th.save(state, buffer)
            archive.writestr(f"{name}.pth", buffer.getvalue())
    return path


def read_model_file(
    path: str | pathlib.Path | io.BufferedIOBase,
    file_format: str,
    max_version: int,
    device: th.device | str = "cpu",
) -> tuple[dict[str, Any], dict[str, dict[str, Any]]]:
    """Read a file written by :func:`write_model_file`.

    Parameters
    ----------
    path : path or binary file object
        A name without suffix is tried with ``.zip`` too.
    file_format : str
        The ``header["format"]`` expected (e.g. ``"algorithms.MultiAgentDQN"``).
    max_version : int
        The newest ``header["format_version"]`` this reader understands.
    device : torch device
        Where to map the tensors.

    Returns
    -------
    header : dict
    state_dicts : dict of str to state dict

    Raises
    ------
    ModelFileError
        For any file that is not a readable model of ``file_format``.
    """
    name = getattr(path, "name", path)
    if isinstance(path, (str, pathlib.Path)):
        candidate = pathlib.Path(path)
        if not candidate.exists() and not candidate.suffix and _zip_path(candidate).exists():
            candidate = _zip_path(candidate)
        if not candidate.is_file():
            raise ModelFileError(f"no model file at {str(path)!r}")
        path, name = candidate, str(candidate)
    try:
        archive = zipfile.ZipFile(path)
    except (zipfile.BadZipFile, OSError) as err:
        raise ModelFileError(f"{name!r} is not a model file (not a readable zip archive: {err})") from None
    with archive:
        members = set(archive.namelist())
        if HEADER_NAME not in members:
            hint = " (it looks like a file of SB3's own format)" if "data" in members else ""
            raise ModelFileError(f"{name!r} is not a model file of this package: it has no {HEADER_NAME}{hint}")
        try:
            header = json.loads(archive.read(HEADER_NAME).decode("utf-8"))
        except Exception as err:  # bad CRC, zlib errors, bad UTF-8, bad JSON
            raise ModelFileError(f"{name!r} is damaged: its {HEADER_NAME} cannot be read ({err})") from None
        if not isinstance(header, dict):
            raise ModelFileError(f"{name!r} is damaged: its {HEADER_NAME} is not a JSON object")
        if header.get("format") != file_format:
            raise ModelFileError(
                f"{name!r} holds a {header.get('format')!r} model, not a {file_format!r} one; "
                "load it with the class that saved it"
            )
        version = header.get("format_version")
        if not isinstance(version, int) or version > max_version:
            raise ModelFileError(
                f"{name!r} has format version {version!r}; this code reads versions up to {max_version} "
                "(update the package)"
            )
        state_dicts = {}
        for member in sorted(members - {HEADER_NAME}):
            if not member.endswith(".pth"):
                continue
            try:
                state_dicts[member[: -len(".pth")]] = th.load(
                    io.BytesIO(archive.read(member)), map_location=device, weights_only=True
                )
            except Exception as err:  # torch raises many kinds here (RuntimeError, UnpicklingError, EOFError ...)
                raise ModelFileError(
                    f"{name!r} is damaged: {member} cannot be read ({type(err).__name__}: {err})"
                ) from None
    return header, state_dicts


__all__ = ["ModelFileError", "json_field", "read_model_file", "space_from_json", "space_to_json", "write_model_file"]
