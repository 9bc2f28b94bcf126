"""Save and load MDPs, costs, policies and C-CMDP / E-CMDP results: one ``.npz`` file each, no pickle.

:func:`save` writes one of

- :class:`~clhf_exact.mdp.FiniteMDP` (P_1 ``(S,)``, P ``(S, A, S)``, r ``(S, A, S)``, H),
- :class:`~clhf_exact.costs.Costs` (c ``(N, S, A, S)``, θ ``(N,)``),
- :class:`~clhf_exact.policy.MarkovPolicy` (π ``(H, S, A)``),
- :class:`~clhf_exact.policy.AugmentedPolicy` (π_h(a | s, C_h) with the MDP and costs of its layered MDP),
- :class:`~clhf_exact.engine.lattice_policy.LatticePolicy` (the dual path's policy on the cost lattice, with its MDP and
  costs; the lattice is rebuilt from them on load and every table checked against it),
- :class:`~clhf_exact.solvers.optimal.ConstrainedResult` (what :func:`~clhf_exact.solvers.optimal.solve_chance_constrained` and
  :func:`~clhf_exact.solvers.optimal.solve_expected_constrained` return, policy included),

to a NumPy ``.npz`` archive (written atomically, see :mod:`clhf_exact._files`) holding the arrays and a JSON header
(entry ``header``: a string) with ``format``, ``version``, ``kind`` and the scalar fields; :func:`load` reads it back
with ``allow_pickle=False`` and rebuilds the object through its own constructor, so every check applies again.

Exactness: costs are stored as their exact integers D·c and D·θ with the scale D (and the floats as given), and the
loaded :class:`Costs` must reproduce those integers, so ties ν = 0 survive. A cost-augmented policy stores the
nodes (s, status, D·C_h) of each layer next to its rows; :func:`load` rebuilds the layered MDP from the stored MDP
and costs and matches the nodes one to one (in whatever order the rebuilt structure has them), and refuses the
file if the node sets differ. A file of another format version, or not written here, raises ``ValueError`` naming
the file and the versions.

Trust: :func:`load` believes nothing in the file. Every failure to read it — any single flipped bit, a truncated or
crafted member, a header of the wrong types, an array header announcing more data than is there, a file past
:data:`MAX_LOAD_BYTES` — is a ``ValueError`` naming the file; the header and arrays must match the SHA-256 checksum
written with them; and a loaded :class:`~clhf_exact.solvers.optimal.ConstrainedResult` is re-evaluated against its policy
(a C-CMDP result always, as its policy carries its MDP and costs; one with a Markov policy against the ``mdp`` and
``costs`` passed to :func:`load`), so that a file cannot make it report numbers that are not its policy's.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import math
import os
import zipfile
from fractions import Fraction
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, cast, overload

import numpy as np

from clhf_exact._files import atomic_write
from clhf_exact.costs import Costs, CostsLike
from clhf_exact.mdp import FiniteMDP
from clhf_exact.policy import AugmentedPolicy, MarkovPolicy
from clhf_exact.results import History

if TYPE_CHECKING:  # imported where they are read or written, as the functions below do
    from clhf_exact.engine.lattice_policy import LatticePolicy
    from clhf_exact.solvers.optimal import ConstrainedResult

#: The ``format`` entry of every header.
FORMAT = "clhf-exact"
#: The version this module writes; a file of a version it cannot read is refused with an explanation. Version 2
#: stores a ConstrainedResult with the fields of the :mod:`clhf_exact.results` family (``multiplier``, ``optimum``,
#: ``relative_gap``, ``wall_time``, ``history``); version 1 files of the other kinds are unchanged and still read.
FORMAT_VERSION = 2
KINDS = ("FiniteMDP", "Costs", "MarkovPolicy", "AugmentedPolicy", "LatticePolicy", "ConstrainedResult")


def save(
    path: str | os.PathLike[str],
    obj: FiniteMDP | Costs | MarkovPolicy | AugmentedPolicy | LatticePolicy | ConstrainedResult,
) -> Path:
    """Write ``obj`` (a FiniteMDP, Costs, MarkovPolicy, AugmentedPolicy, LatticePolicy or ConstrainedResult) to ``path``.

    The file is an ``.npz`` archive (the name is used as given; ``.npz`` is the natural suffix), replaced atomically.
    Returns the path.
    """
    arrays: dict[str, np.ndarray] = {}
    header = {"format": FORMAT, "version": FORMAT_VERSION, "kind": _kind(obj)}
    header["content"] = _encode(obj, "", arrays)
    from clhf_exact._version import __version__

    header["package_version"] = __version__
    header["digest"] = _digest(header, arrays)
    arrays["header"] = np.array(json.dumps(header, allow_nan=False))

    def write(handle) -> None:
        # As keywords, the stubs would also match the arrays against allow_pickle.
        np.savez_compressed(handle, **cast(dict[str, Any], arrays))

    return atomic_write(path, write)


@overload
def load(
    path: str | os.PathLike[str],
    kind: Literal["FiniteMDP"],
    *,
    mdp: FiniteMDP | None = None,
    costs: CostsLike | None = None,
) -> FiniteMDP: ...
@overload
def load(
    path: str | os.PathLike[str],
    kind: Literal["Costs"],
    *,
    mdp: FiniteMDP | None = None,
    costs: CostsLike | None = None,
) -> Costs: ...
@overload
def load(
    path: str | os.PathLike[str],
    kind: Literal["MarkovPolicy"],
    *,
    mdp: FiniteMDP | None = None,
    costs: CostsLike | None = None,
) -> MarkovPolicy: ...
@overload
def load(
    path: str | os.PathLike[str],
    kind: Literal["AugmentedPolicy"],
    *,
    mdp: FiniteMDP | None = None,
    costs: CostsLike | None = None,
) -> AugmentedPolicy: ...
@overload
def load(
    path: str | os.PathLike[str],
    kind: Literal["LatticePolicy"],
    *,
    mdp: FiniteMDP | None = None,
    costs: CostsLike | None = None,
) -> LatticePolicy: ...
@overload
def load(
    path: str | os.PathLike[str],
    kind: Literal["ConstrainedResult"],
    *,
    mdp: FiniteMDP | None = None,
    costs: CostsLike | None = None,
) -> ConstrainedResult: ...
@overload
def load(
    path: str | os.PathLike[str],
    kind: str | None = None,
    *,
    mdp: FiniteMDP | None = None,
    costs: CostsLike | None = None,
) -> FiniteMDP | Costs | MarkovPolicy | AugmentedPolicy | LatticePolicy | ConstrainedResult: ...
def load(
    path: str | os.PathLike[str],
    kind: str | None = None,
    *,
    mdp: FiniteMDP | None = None,
    costs: CostsLike | None = None,
) -> FiniteMDP | Costs | MarkovPolicy | AugmentedPolicy | LatticePolicy | ConstrainedResult:
    """Read an object written by :func:`save`; ``kind`` (e.g. ``"Costs"``), if given, must be the file's kind.

    Nothing in the file is trusted: the archive is read member by member within :data:`MAX_LOAD_BYTES` (an array
    header that announces more data than its member holds is refused before anything is allocated), the JSON
    header is checked field by field (integers are integers, not ``true``, ``1.0`` or ``3.7``), every object is
    rebuilt through its own constructor, and the arrays and header must match the SHA-256 checksum :func:`save`
    stores with them (files written before it was stored have none). A :class:`ConstrainedResult` is re-evaluated:
    the return, violation probability and expected costs of its policy must be the stored ones (to
    :data:`REEVALUATION_TOLERANCE`) and the stored status, constraint gap, optimum and times must follow from them.
    A result with an :class:`AugmentedPolicy` (the C-CMDP) carries its MDP and costs; one with a
    :class:`MarkovPolicy` (E-CMDP, unconstrained) does not, and is re-evaluated against ``mdp`` and ``costs`` when
    they are given (otherwise only its internal consistency and checksum are checked).

    Args:
        path: the file.
        kind: the expected kind, or None.
        mdp, costs: the :class:`FiniteMDP` and :class:`Costs` (or ``(N, S, A, S)`` array) a result was solved for
            (results only; for a C-CMDP result they must be those its policy carries).

    Raises:
        ValueError: naming the file, if it is not a file of this format, is damaged (any corruption: a bit
            flipped anywhere in it, a truncated or crafted member or header), is of another format version, holds
            another kind than ``kind``, or its contents fail the object's checks (costs whose exact integers do
            not come back, a policy whose nodes do not match the rebuilt layered MDP, a result whose numbers are not
            its policy's).
        FileNotFoundError: if there is no such file.
    """
    path = Path(path)
    if kind is not None and kind not in KINDS:
        raise ValueError(f"kind: expected one of {KINDS} or None, got {kind!r}")
    arrays = _read_archive(path)
    if "header" not in arrays or arrays["header"].dtype.kind != "U" or arrays["header"].ndim != 0:
        raise ValueError(f"{path}: expected a clhf_exact .npz file written by clhf_exact.save, found no JSON header")
    try:
        header = json.loads(str(arrays["header"]), parse_constant=_refuse_constant)
    except (ValueError, RecursionError) as error:
        raise ValueError(f"{path}: the JSON header does not parse ({type(error).__name__}: {error})") from None
    if not isinstance(header, dict) or header.get("format") != FORMAT:
        found = header.get("format") if isinstance(header, dict) else type(header).__name__
        raise ValueError(f"{path}: expected format {FORMAT!r}, got {found!r:.100}")
    version = header.get("version")
    written_by = header.get("package_version") if isinstance(header.get("package_version"), str) else "?"
    if version == 1 and type(version) is int and header.get("kind") == "ConstrainedResult":
        raise ValueError(
            f"{path}: a ConstrainedResult of format version 1 (written by clhf_exact "
            f"{written_by}) has the fields before the one result family (``multipliers`` for "
            f"``multiplier``, no ``optimum``/``relative_gap``/``wall_time``); this clhf_exact reads ConstrainedResult "
            f"files of version {FORMAT_VERSION} only: solve the problem again and save the new result"
        )
    # type(...) is int: JSON true and 1.0 compare equal to 1 but are not a version number.
    if type(version) is not int or version not in (1, FORMAT_VERSION):
        raise ValueError(
            f"{path}: format version {version!r:.100} (written by clhf_exact {written_by}) is not "
            f"readable by this clhf_exact, which reads version {FORMAT_VERSION}; load it with the clhf_exact release "
            "that wrote it and save it again from there in a form both read (e.g. the arrays themselves)"
        )
    if not isinstance(header.get("kind"), str) or header["kind"] not in KINDS:
        raise ValueError(f"{path}: expected a kind in {KINDS}, got {header.get('kind')!r:.100}")
    if kind is not None and header["kind"] != kind:
        raise ValueError(f"{path}: expected a {kind}, the file holds a {header['kind']}")
    if (mdp is not None or costs is not None) and header["kind"] != "ConstrainedResult":
        raise ValueError(
            f"mdp, costs: expected None for a {header['kind']} (they are for re-evaluating a ConstrainedResult)"
        )
    try:
        obj = _decode(header["kind"], header["content"], "", arrays)
        if header["kind"] == "ConstrainedResult":
            _check_result(obj, mdp, costs)
    except (KeyError, TypeError, IndexError, AttributeError, ArithmeticError, RecursionError) as error:
        raise ValueError(f"{path}: the file is incomplete or damaged ({type(error).__name__}: {error})") from None
    except ValueError as error:
        raise ValueError(f"{path}: {error}") from None
    # Checked last, so that a damaged part is named by the check it fails when there is one.
    if "digest" in header and header["digest"] != _digest(header, arrays):
        raise ValueError(
            f"{path}: the arrays and header do not match the SHA-256 checksum stored with them: the file "
            "was damaged or edited"
        )
    return obj


#: Largest total uncompressed size of the arrays :func:`load` reads (bytes); a larger file is refused in seconds.
MAX_LOAD_BYTES = 4 * 2**30
#: Largest allowed |stored − re-evaluated| (relative to max(1, |value|)) of a loaded result's return, violation
#: probability and expected costs: the engine recomputes the same numbers, so this is round-off across machines.
REEVALUATION_TOLERANCE = 1e-9
#: The dtype kinds :func:`save` writes (bool, integers, floats, the header string); anything else is refused.
_ARRAY_KINDS = "biufU"


def _refuse_constant(name: str):
    raise ValueError(f"non-finite number {name} (save writes none)")


def _read_archive(path: Path) -> dict[str, np.ndarray]:
    """The arrays of the ``.npz`` file ``path`` by name, each member checked before it is allocated."""
    try:
        with zipfile.ZipFile(path) as archive:
            members = archive.infolist()
            names = [member.filename for member in members]
            if len(set(names)) != len(names):
                raise ValueError(f"repeated member names {sorted(n for n in set(names) if names.count(n) > 1)}")
            total = sum(member.file_size for member in members)
            if total > MAX_LOAD_BYTES:
                raise _TooLarge(
                    f"its arrays take {total} bytes uncompressed, more than MAX_LOAD_BYTES = "
                    f"{MAX_LOAD_BYTES} (clhf_exact.io.persistence.MAX_LOAD_BYTES; raise it to read the file)"
                )
            arrays = {}
            for member in members:
                if not member.filename.endswith(".npy"):
                    raise ValueError(f"member {member.filename!r:.100} is not a .npy array")
                arrays[member.filename[:-4]] = _parse_npy(member.filename, archive.read(member))
            return arrays
    except (FileNotFoundError, MemoryError):
        raise
    except _TooLarge as error:
        raise ValueError(f"{path}: {error}") from None
    except Exception as error:  # noqa: BLE001 - zipfile, zlib and numpy raise a dozen types on a damaged file
        raise ValueError(
            f"{path}: expected a clhf_exact .npz file written by clhf_exact.save, could not read it "
            f"({type(error).__name__}: {error})"
        ) from None


class _TooLarge(Exception):
    """A file past :data:`MAX_LOAD_BYTES`."""


def _parse_npy(name: str, data: bytes) -> np.ndarray:
    """The array in the ``.npy`` bytes ``data``, whose header must announce exactly the data that follows it."""
    stream = io.BytesIO(data)
    version = np.lib.format.read_magic(stream)
    if version == (1, 0):
        shape, fortran_order, dtype = np.lib.format.read_array_header_1_0(stream)
    elif version == (2, 0):
        shape, fortran_order, dtype = np.lib.format.read_array_header_2_0(stream)
    else:
        raise ValueError(f"member {name!r}: .npy version {version} is not one numpy.savez writes")
    if dtype.kind not in _ARRAY_KINDS or dtype.fields is not None or dtype.subdtype is not None:
        raise ValueError(f"member {name!r}: dtype {dtype} is not one clhf_exact.save writes")
    count = math.prod(shape)
    announced, held = count * dtype.itemsize, len(data) - stream.tell()
    if announced != held:
        raise ValueError(
            f"member {name!r}: its header announces shape {shape} of {dtype} ({announced} bytes), "
            f"but it holds {held} bytes"
        )
    array = np.frombuffer(data, dtype=dtype, count=count, offset=stream.tell())
    array = array.reshape(shape[::-1]).T if fortran_order else array.reshape(shape)
    return np.array(array, dtype=dtype.newbyteorder("="))


def _digest(header: dict, arrays: dict) -> str:
    """SHA-256 of the header (without its digest) and of every array but the header (name, dtype, shape, bytes)."""
    digest = hashlib.sha256(json.dumps({k: v for k, v in header.items() if k != "digest"}, sort_keys=True).encode())
    for name in sorted(arrays):
        if name == "header":
            continue
        array = np.array(arrays[name], order="C")
        array = array.astype(array.dtype.newbyteorder("<"))
        digest.update(json.dumps([name, array.dtype.str, list(array.shape)]).encode())
        digest.update(array.tobytes())
    return digest.hexdigest()


def _kind(obj) -> str:
    from clhf_exact.engine.lattice_policy import LatticePolicy
    from clhf_exact.solvers.optimal import ConstrainedResult

    for cls in (FiniteMDP, Costs, MarkovPolicy, AugmentedPolicy, LatticePolicy, ConstrainedResult):
        if isinstance(obj, cls):
            return cls.__name__
    raise TypeError(f"obj: expected one of {KINDS}, got {type(obj).__module__}.{type(obj).__qualname__}")


def _encode(obj, prefix: str, arrays: dict) -> dict:
    """Put the arrays of ``obj`` into ``arrays`` under ``prefix`` and return its JSON-able header content."""
    kind = _kind(obj)
    if kind == "FiniteMDP":
        for name in ("initial", "transition", "reward"):
            arrays[prefix + name] = np.asarray(getattr(obj, name))
        return {"horizon": obj.horizon, "fingerprint": obj.fingerprint}
    if kind == "Costs":
        arrays[prefix + "values"] = np.asarray(obj.values)
        arrays[prefix + "thresholds"] = np.asarray(obj.thresholds)
        arrays[prefix + "integer_values"] = np.asarray(obj.integer_values)
        arrays[prefix + "integer_thresholds"] = np.asarray(obj.integer_thresholds)
        return {
            "scale": int(obj.scale),
            "bounded": bool(obj.bounded),
            "denominator": None if obj.denominator is None else int(obj.denominator),
        }
    if kind == "MarkovPolicy":
        arrays[prefix + "probs"] = np.asarray(obj.probs)
        return {}
    if kind == "AugmentedPolicy":
        layered = obj.layered
        content: dict[str, Any] = {
            "mdp": _encode(layered.mdp, prefix + "mdp.", arrays),
            "costs": _encode(layered.costs, prefix + "costs.", arrays),
            "collapse": bool(layered.collapse),
        }
        layers = layered.layers[:-1]
        arrays[prefix + "layer_sizes"] = np.array([layer.size for layer in layers], dtype=np.int64)
        arrays[prefix + "node_states"] = np.concatenate([layer.states for layer in layers])
        arrays[prefix + "node_status"] = np.concatenate([layer.status for layer in layers])
        arrays[prefix + "node_cumulative"] = np.concatenate([layer.cumulative for layer in layers])
        arrays[prefix + "probs"] = np.concatenate(obj.probs)
        return content
    if kind == "LatticePolicy":
        return _encode_lattice_policy(obj, prefix, arrays)
    content = {"fields": {}, "arrays": [], "policy_kind": _kind(obj.policy)}
    for field in dataclasses.fields(obj):
        value = getattr(obj, field.name)
        if field.name == "policy":
            content["policy"] = _encode(value, prefix + "policy.", arrays)
        elif field.name == "history":
            for key, array in value.items():
                arrays[f"{prefix}history.{key}"] = array
            content["history"] = list(value)
        elif isinstance(value, np.ndarray):
            arrays[prefix + field.name] = value
            content["arrays"].append(field.name)
        elif isinstance(value, float) or isinstance(value, np.floating):
            # Through the archive, not JSON: NaN (no costs, no solver figure) must survive.
            arrays[prefix + field.name] = np.float64(value)
            content["arrays"].append(field.name)
        elif value is None or isinstance(value, (str, bool, int, np.integer)):
            content["fields"][field.name] = value if not isinstance(value, np.integer) else int(value)
        else:
            raise TypeError(f"obj.{field.name}: cannot save a {type(value).__name__} field of a ConstrainedResult")
    return content


@overload
def _integer(content: dict, key: str, minimum: int | None = None, *, optional: Literal[False] = False) -> int: ...
@overload
def _integer(content: dict, key: str, minimum: int | None = None, *, optional: bool) -> int | None: ...
def _integer(content: dict, key: str, minimum: int | None = None, *, optional: bool = False) -> int | None:
    """``content[key]`` if it is a JSON integer (not ``true``, ``1.0`` or ``3.7``) >= ``minimum``."""
    value = content[key]
    if value is None and optional:
        return None
    if type(value) is not int or (minimum is not None and value < minimum):
        bound = "" if minimum is None else f" >= {minimum}"
        raise ValueError(f"the header's {key!r} must be an integer{bound}, got {value!r:.100}")
    return value


def _entry(content: dict, key: str, kinds: type | tuple[type, ...]):
    """``content[key]`` if it is of the JSON type ``kinds``."""
    value = content[key]
    if not isinstance(value, kinds):
        names = kinds.__name__ if isinstance(kinds, type) else " or ".join(k.__name__ for k in kinds)
        raise ValueError(f"the header's {key!r} must be a {names}, got {type(value).__name__}")
    return value


def _array(arrays: dict, name: str, kinds: str, ndim: int | None = None) -> np.ndarray:
    """``arrays[name]`` if its dtype kind is one of ``kinds`` (and it has ``ndim`` axes)."""
    array = arrays[name]
    if array.dtype.kind not in kinds or (ndim is not None and array.ndim != ndim):
        wanted = f"{ndim}-dimensional " if ndim is not None else ""
        raise ValueError(f"array {name!r} must be a {wanted}array of kind {kinds!r}, got {array.dtype} {array.shape}")
    return array


def _decode(kind: str, content, prefix: str, arrays: dict):
    if not isinstance(content, dict):
        raise ValueError(f"the header's content of a {kind} must be an object, got {type(content).__name__}")
    if kind == "FiniteMDP":
        horizon = _integer(content, "horizon", 1)
        fingerprint = _entry(content, "fingerprint", str)
        initial, transition, reward = (
            _array(arrays, prefix + name, "f") for name in ("initial", "transition", "reward")
        )
        mdp = FiniteMDP(initial, transition, reward, horizon)
        if mdp.fingerprint != fingerprint:
            raise ValueError(
                f"the MDP's contents do not match the fingerprint stored with them "
                f"({mdp.fingerprint} != {fingerprint:.100}): the file is damaged"
            )
        return mdp
    if kind == "Costs":
        return _decode_costs(content, prefix, arrays)
    if kind == "MarkovPolicy":
        return MarkovPolicy(_array(arrays, prefix + "probs", "f", 3))
    if kind == "AugmentedPolicy":
        return _decode_augmented(content, prefix, arrays)
    if kind == "LatticePolicy":
        return _decode_lattice_policy(content, prefix, arrays)
    from clhf_exact.solvers.optimal import ConstrainedResult

    fields = _entry(content, "fields", dict)
    names = _entry(content, "arrays", list)
    history = _entry(content, "history", list)
    policy_kind = _entry(content, "policy_kind", str)
    if policy_kind not in ("MarkovPolicy", "AugmentedPolicy", "LatticePolicy"):
        raise ValueError(
            f"the result's policy must be a MarkovPolicy, an AugmentedPolicy or a LatticePolicy, got {policy_kind!r:.100}"
        )
    if not all(isinstance(name, str) for name in names + history):
        raise ValueError("the header's 'arrays' and 'history' must list names")
    values = {}
    for name, value in fields.items():
        if value is not None and type(value) not in (str, bool, int):
            raise ValueError(
                f"the result's field {name!r:.100} must be a string, integer, boolean or null, got "
                f"{type(value).__name__}"
            )
        values[name] = value
    for name in names:
        array = _array(arrays, prefix + name, "f")
        values[name] = float(array) if array.ndim == 0 else array
    values["policy"] = _decode(policy_kind, content["policy"], prefix + "policy.", arrays)
    values["history"] = History({key: _array(arrays, f"{prefix}history.{key}", "f", 1) for key in history})
    expected = {field.name for field in dataclasses.fields(ConstrainedResult)}
    if set(values) != expected:
        raise ValueError(
            f"the saved result has fields {sorted(set(values) ^ expected)} that this clhf_exact's "
            "ConstrainedResult does not have (or lacks)"
        )
    _check_result_fields(values)
    return ConstrainedResult(**values)


#: The kind of each ConstrainedResult field as :func:`save` writes it: "float" a 0-d float array, "vector" a 1-d
#: float array, "str", "int" (>= 0), "int?" (or null), "delta" a float in [0, 1] or null, "multiplier" a float
#: or a vector.
_RESULT_FIELDS = {
    "status": "str",
    "message": "str",
    "problem": "str",
    "solver_status": "str",
    "solver": "str",
    "value": "float",
    "violation_probability": "float",
    "optimum": "float",
    "relative_gap": "float",
    "wall_time": "float",
    "lp_value": "float",
    "lp_violation_probability": "float",
    "constraint_gap": "float",
    "discrepancy": "float",
    "build_time": "float",
    "solve_time": "float",
    "solver_time": "float",
    "expected_costs": "vector",
    "lp_expected_costs": "vector",
    "n_variables": "int",
    "n_constraints": "int",
    "iterations": "int?",
    "delta": "delta",
    "multiplier": "multiplier",
}


def _check_result_fields(values: dict) -> None:
    """Each field of a result is of the type the solvers give it (``status`` a string, ``value`` a number ...)."""
    for name, kind in _RESULT_FIELDS.items():
        value = values[name]
        ok = {
            "str": isinstance(value, str),
            "float": isinstance(value, float),
            "vector": isinstance(value, np.ndarray) and value.ndim == 1,
            "int": type(value) is int and value >= 0,
            "int?": value is None or (type(value) is int and value >= 0),
            "delta": value is None or (isinstance(value, float) and 0.0 <= value <= 1.0),
            "multiplier": isinstance(value, float) or (isinstance(value, np.ndarray) and value.ndim == 1),
        }[kind]
        if not ok:
            shown = f"array of shape {value.shape}" if isinstance(value, np.ndarray) else repr(value)
            raise ValueError(f"the result's {name!r} must be {_KIND_TEXT[kind]}, got {shown:.100}")


_KIND_TEXT = {
    "str": "a string",
    "float": "a number",
    "vector": "a 1-dimensional array",
    "int": "an integer >= 0",
    "int?": "an integer >= 0 or null",
    "delta": "a number in [0, 1] or null",
    "multiplier": "a number or a 1-dimensional array",
}

#: The statuses :mod:`clhf_exact.solvers.optimal` gives each problem.
_STATUSES = {
    "C-CMDP": ("optimal", "optimal_inaccurate", "optimal_violating"),
    "E-CMDP": ("optimal", "optimal_inaccurate", "optimal_violating"),
    "unconstrained": ("optimal",),
}


def _check_result(result, mdp, costs) -> None:
    """Re-evaluate a loaded :class:`ConstrainedResult`: its numbers must be its policy's, its verdicts theirs."""
    from clhf_exact._validation import ROUND_OFF
    from clhf_exact.costs import as_costs
    from clhf_exact.engine.evaluation import expected_costs, expected_return, violation_probability
    from clhf_exact.engine.lattice_policy import LatticePolicy

    problem, policy = result.problem, result.policy
    if problem not in _STATUSES:
        raise ValueError(f"the result's problem must be one of {tuple(_STATUSES)}, got {problem!r:.100}")
    if result.status not in _STATUSES[problem]:
        raise ValueError(
            f"the status of a {problem} result must be one of {_STATUSES[problem]}, got {result.status!r:.100}"
        )
    augmented = isinstance(policy, AugmentedPolicy) or isinstance(policy, LatticePolicy)
    if augmented != (problem == "C-CMDP"):
        raise ValueError(
            f"a {problem} result must hold a "
            f"{'AugmentedPolicy or LatticePolicy' if problem == 'C-CMDP' else 'MarkovPolicy'}, got "
            f"{type(policy).__name__}"
        )
    if (result.delta is None) != (problem != "C-CMDP"):
        raise ValueError(
            f"a {problem} result must have delta {'in [0, 1]' if problem == 'C-CMDP' else 'None'}, got {result.delta!r}"
        )
    n_constraints = len(result.expected_costs)
    if len(result.lp_expected_costs) != n_constraints:
        raise ValueError(
            f"the result has {n_constraints} expected costs but {len(result.lp_expected_costs)} solver values of them"
        )
    if isinstance(result.multiplier, np.ndarray) != (problem == "E-CMDP") or (
        problem == "E-CMDP" and len(result.multiplier) != n_constraints
    ):
        raise ValueError(
            f"the multiplier of a {problem} result must be "
            f"{'one per constraint' if problem == 'E-CMDP' else 'a number'}, got {result.multiplier!r}"
        )
    if augmented:
        carrier = policy.layered if isinstance(policy, AugmentedPolicy) else policy.lattice
        carried_mdp, carried_costs = carrier.mdp, carrier.costs
        if mdp is not None and mdp.fingerprint != carried_mdp.fingerprint:
            raise ValueError("mdp: expected the MDP the result's policy was solved for, got another MDP")
        if costs is not None and as_costs(costs, None, carried_mdp).fingerprint != carried_costs.fingerprint:
            raise ValueError("costs: expected the costs the result's policy was solved for, got other costs")
        mdp, costs = carried_mdp, carried_costs
        if n_constraints != costs.n_constraints:
            raise ValueError(
                f"the result has {n_constraints} expected costs, its policy's costs have N = {costs.n_constraints}"
            )
    elif mdp is not None:
        policy.check_compatible(mdp)
        costs = None if costs is None else as_costs(costs, None, mdp)
    elif costs is not None:
        raise ValueError(
            "costs: a result with a Markov policy is re-evaluated against mdp and costs together; pass mdp= too"
        )
    if mdp is not None:
        recomputed: dict[str, Any] = {"value": expected_return(mdp, policy)}
        if costs is not None:
            recomputed["violation_probability"] = violation_probability(mdp, policy, costs)
            recomputed["expected_costs"] = np.asarray(expected_costs(mdp, policy, costs), dtype=float)
        for name, exact in recomputed.items():
            stored = np.asarray(getattr(result, name), dtype=float)
            if stored.shape != np.shape(exact) or not np.all(
                np.abs(stored - exact) <= REEVALUATION_TOLERANCE * np.maximum(1.0, np.abs(exact))
            ):
                raise ValueError(
                    f"the result's {name} {stored.tolist()} is not that of its policy, "
                    f"{np.asarray(exact).tolist()} (re-evaluated exactly): the file was damaged or "
                    "edited, or mdp/costs are not those it was solved for"
                )
    # What the solvers derive from those numbers (the same float operations, so equal exactly).
    derived = {"optimum": result.value, "relative_gap": 0.0, "wall_time": result.build_time + result.solve_time}
    if problem == "C-CMDP":
        derived["constraint_gap"] = result.delta - result.violation_probability
    elif problem == "E-CMDP" and n_constraints:
        derived["constraint_gap"] = -float(np.max(result.expected_costs))
    for name, expected in derived.items():
        if getattr(result, name) != expected:
            raise ValueError(
                f"the result's {name} {getattr(result, name)!r} does not follow from its other fields "
                f"(expected {expected!r}): the file was damaged or edited"
            )
    if problem == "C-CMDP" and (result.status == "optimal_violating") != (-result.constraint_gap > ROUND_OFF):
        raise ValueError(
            f"the result's status {result.status!r} contradicts its violation probability "
            f"{result.violation_probability!r} at delta = {result.delta!r}: the file was damaged or edited"
        )


def _decode_costs(content: dict, prefix: str, arrays: dict) -> Costs:
    values, thresholds = _array(arrays, prefix + "values", "f", 4), _array(arrays, prefix + "thresholds", "f", 1)
    integer_values = _array(arrays, prefix + "integer_values", "iu", 4)
    integer_thresholds = _array(arrays, prefix + "integer_thresholds", "iu", 1)
    scale, denominator = _integer(content, "scale", 1), _integer(content, "denominator", 1, optional=True)
    bounded = _entry(content, "bounded", bool)

    def matches(costs: Costs) -> bool:
        return (
            costs.scale == scale
            and np.array_equal(costs.integer_values, integer_values)
            and np.array_equal(costs.integer_thresholds, integer_thresholds)
        )

    costs: Costs | None
    if denominator is not None:
        costs = Costs(values, thresholds, bounded=bounded, denominator=int(denominator))
    else:
        # Floats that are short rationals come back exactly from the floats (fast); costs given as fractions whose
        # floats are not short rationals come back from the exact integers.
        try:
            costs = Costs(values, thresholds, bounded=bounded)
        except ValueError:
            costs = None
        if costs is None or not matches(costs):
            as_fraction = np.vectorize(lambda v: Fraction(int(v), scale), otypes=[object])
            costs = Costs(as_fraction(integer_values), as_fraction(integer_thresholds), bounded=bounded)
    if not matches(costs) or not np.array_equal(costs.values, values):
        raise ValueError(
            f"the costs do not come back exactly (scale {costs.scale} vs stored {scale}): the file is damaged"
        )
    return costs


def _decode_augmented(content: dict, prefix: str, arrays: dict) -> AugmentedPolicy:
    from clhf_exact.engine.augmented import build_layered_mdp, layered_mdp

    mdp = _decode("FiniteMDP", content["mdp"], prefix + "mdp.", arrays)
    costs = _decode("Costs", content["costs"], prefix + "costs.", arrays)
    collapse = _entry(content, "collapse", bool)
    sizes = _array(arrays, prefix + "layer_sizes", "iu", 1)
    if len(sizes) != mdp.horizon:
        raise ValueError(f"the policy has {len(sizes)} layers, expected H = {mdp.horizon}")
    states, status = _array(arrays, prefix + "node_states", "iu", 1), _array(arrays, prefix + "node_status", "iu", 1)
    cumulative, probs = _array(arrays, prefix + "node_cumulative", "iu"), _array(arrays, prefix + "probs", "f", 2)
    n_nodes = int(sizes.sum()) if np.all(sizes >= 0) else -1
    if (
        n_nodes < 0
        or {len(states), len(status), len(cumulative), len(probs)} != {n_nodes}
        or (cumulative.ndim != 2 or cumulative.shape[1] != costs.n_constraints or probs.shape[1] != mdp.n_actions)
    ):
        raise ValueError(
            f"the policy's node arrays do not fit together: layer sizes sum to {n_nodes}, node states "
            f"{states.shape}, status {status.shape}, cumulative costs {cumulative.shape} (N = "
            f"{costs.n_constraints}), probabilities {probs.shape} (A = {mdp.n_actions})"
        )
    layered = layered_mdp(mdp, costs) if collapse else build_layered_mdp(mdp, costs, collapse=False)
    bounds = np.concatenate([[0], np.cumsum(sizes)])
    tables = []
    for h in range(mdp.horizon):
        layer = layered.layers[h]
        part = slice(bounds[h], bounds[h + 1])
        saved = _node_columns(states[part], status[part], cumulative[part])
        rebuilt = _node_columns(layer.states, layer.status, layer.cumulative)
        saved_order, rebuilt_order = np.lexsort(saved.T[::-1]), np.lexsort(rebuilt.T[::-1])
        if saved.shape != rebuilt.shape or not np.array_equal(saved[saved_order], rebuilt[rebuilt_order]):
            raise ValueError(
                f"the policy's nodes of layer h = {h} ({len(saved)}) do not match those of the layered "
                f"MDP rebuilt from the stored MDP and costs ({len(rebuilt)})"
            )
        table = np.empty((layer.size, mdp.n_actions))
        table[rebuilt_order] = probs[part][saved_order]
        tables.append(table)
    return AugmentedPolicy(layered, tuple(tables))


def _node_columns(states: np.ndarray, status: np.ndarray, cumulative: np.ndarray) -> np.ndarray:
    """int64 ``(n_h, 2 + N)``: one row (state, status, D·C) per node."""
    return np.column_stack(
        [states.astype(np.int64), status.astype(np.int64), cumulative.astype(np.int64).reshape(len(states), -1)]
    )


def _encode_lattice_policy(policy, prefix: str, arrays: dict) -> dict:
    """A :class:`~clhf_exact.engine.lattice_policy.LatticePolicy`: its MDP and costs (the lattice is rebuilt from
    them), and its per-layer tables concatenated layer after layer."""
    lattice = policy.lattice
    content = {
        "mdp": _encode(lattice.mdp, prefix + "mdp.", arrays),
        "costs": _encode(lattice.costs, prefix + "costs.", arrays),
        "mixed": policy.high is not None,
        "mixed_costs": policy.mixed_costs is not None,
    }
    arrays[prefix + "low"] = np.concatenate([table.ravel() for table in policy.low])
    arrays[prefix + "violated_low"] = np.stack(policy.violated_low)
    if policy.high is not None:
        arrays[prefix + "high"] = np.concatenate([table.ravel() for table in policy.high])
        arrays[prefix + "violated_high"] = np.stack(policy.violated_high)
        arrays[prefix + "violated_shares"] = np.stack(policy.violated_shares)
        arrays[prefix + "share_counts"] = np.array([len(indices) for indices, _ in policy.shares], dtype=np.int64)
        arrays[prefix + "share_indices"] = np.concatenate([indices for indices, _ in policy.shares]).astype(np.int64)
        arrays[prefix + "share_values"] = np.concatenate([share for _, share in policy.shares]).astype(np.float64)
    if policy.mixed_costs is not None:
        arrays[prefix + "mixed_costs"] = np.asarray(policy.mixed_costs, dtype=np.float64)
    return content


def _decode_lattice_policy(content: dict, prefix: str, arrays: dict):
    """Rebuild the lattice from the stored MDP and costs and check every table against it: shapes (S, P_h) per layer,
    actions in [0, A), the mixing shares' node indices sorted and within the layer, probabilities in [0, 1]."""
    from clhf_exact.engine.lattice import cost_lattice
    from clhf_exact.engine.lattice_policy import LatticePolicy

    mdp = _decode("FiniteMDP", content["mdp"], prefix + "mdp.", arrays)
    costs = _decode("Costs", content["costs"], prefix + "costs.", arrays)
    mixed, with_costs = _entry(content, "mixed", bool), _entry(content, "mixed_costs", bool)
    lattice = cost_lattice(mdp, costs)
    n_states, n_actions, horizon = mdp.n_states, mdp.n_actions, mdp.horizon
    sizes = [n_states * lattice.box(h) for h in range(horizon)]
    bounds = np.concatenate([[0], np.cumsum(sizes)])

    def actions(name: str, shape: tuple) -> np.ndarray:
        array = _array(arrays, prefix + name, "iu")
        if array.shape != shape or (array.size and (array.min() < 0 or array.max() >= n_actions)):
            raise ValueError(
                f"the lattice policy's {name} must be {shape} actions in [0, {n_actions}), got {array.shape} "
                f"in [{array.min() if array.size else '-'}, {array.max() if array.size else '-'}]"
            )
        array = array.astype(np.int8)
        array.setflags(write=False)
        return array

    def per_layer(flat: np.ndarray) -> tuple:
        tables = tuple(flat[bounds[h] : bounds[h + 1]].reshape(n_states, -1) for h in range(horizon))
        for table in tables:
            table.setflags(write=False)
        return tables

    def rows(array: np.ndarray) -> tuple:
        out = tuple(np.array(row) for row in array)
        for row in out:
            row.setflags(write=False)
        return out

    low = per_layer(actions("low", (int(bounds[-1]),)))
    violated_low = rows(actions("violated_low", (horizon, n_states)))
    high = violated_high = shares = violated_shares = None
    if mixed:
        high = per_layer(actions("high", (int(bounds[-1]),)))
        violated_high = rows(actions("violated_high", (horizon, n_states)))
        probability = _array(arrays, prefix + "violated_shares", "f", 2)
        if probability.shape != (horizon, n_states) or np.any(~((probability >= 0) & (probability <= 1))):
            raise ValueError(f"the lattice policy's violated_shares must be ({horizon}, {n_states}) in [0, 1]")
        violated_shares = rows(probability)
        counts = _array(arrays, prefix + "share_counts", "iu", 1)
        indices, values = (
            _array(arrays, prefix + "share_indices", "iu", 1),
            _array(arrays, prefix + "share_values", "f", 1),
        )
        if len(counts) != horizon or np.any(counts < 0) or {int(counts.sum())} != {len(indices), len(values)}:
            raise ValueError(
                f"the lattice policy's shares do not fit together: {len(counts)} layer counts (H = {horizon}) "
                f"summing to {int(counts.sum())}, {len(indices)} node indices, {len(values)} probabilities"
            )
        starts = np.concatenate([[0], np.cumsum(counts)])
        layer_shares = []
        for h in range(horizon):
            part = slice(starts[h], starts[h + 1])
            layer_indices, layer_values = indices[part].astype(np.int64), values[part].astype(np.float64)
            if np.any(np.diff(layer_indices) <= 0) or (
                len(layer_indices) and (layer_indices[0] < 0 or layer_indices[-1] >= sizes[h])
            ):
                raise ValueError(
                    f"the lattice policy's share indices of layer h = {h} must be increasing in [0, {sizes[h]})"
                )
            if np.any(~((layer_values >= 0) & (layer_values <= 1))):
                raise ValueError(f"the lattice policy's shares of layer h = {h} must be probabilities in [0, 1]")
            for array in (layer_indices, layer_values):
                array.setflags(write=False)
            layer_shares.append((layer_indices, layer_values))
        shares = tuple(layer_shares)
    mixed_costs = None
    if with_costs:
        mixed_costs = _array(arrays, prefix + "mixed_costs", "f", 1)
        if mixed_costs.shape != (costs.n_constraints,):
            raise ValueError(
                f"the lattice policy's mixed_costs must be ({costs.n_constraints},), got {mixed_costs.shape}"
            )
        mixed_costs = np.array(mixed_costs)
        mixed_costs.setflags(write=False)
    return LatticePolicy(lattice, low, high, shares, violated_low, violated_high, violated_shares, mixed_costs)
