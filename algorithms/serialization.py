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
whose message names the file and the problem.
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


def space_from_json(data: dict[str, Any]) -> spaces.Space:
    """Inverse of :func:`space_to_json`."""
    kind = data["type"]
    if kind == "Box":
        dtype = np.dtype(data["dtype"])
        shape = tuple(data["shape"])
        low = np.broadcast_to(np.asarray(data["low"], dtype=dtype), shape)
        high = np.broadcast_to(np.asarray(data["high"], dtype=dtype), shape)
        return spaces.Box(low=low, high=high, shape=shape, dtype=dtype)
    if kind == "Discrete":
        return spaces.Discrete(int(data["n"]), start=int(data["start"]))
    if kind == "Dict":
        return spaces.Dict({key: space_from_json(sub) for key, sub in data["spaces"].items()})
    raise ValueError(f"unknown space type {kind!r}")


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


__all__ = ["ModelFileError", "read_model_file", "space_from_json", "space_to_json", "write_model_file"]
