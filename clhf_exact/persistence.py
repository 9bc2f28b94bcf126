"""Save and load MDPs, costs, policies and C-CMDP / E-CMDP results: one ``.npz`` file each, no pickle.

:func:`save` writes one of

- :class:`~clhf_exact.mdp.FiniteMDP` (P_1 ``(S,)``, P ``(S, A, S)``, r ``(S, A, S)``, H),
- :class:`~clhf_exact.costs.Costs` (c ``(N, S, A, S)``, θ ``(N,)``),
- :class:`~clhf_exact.policy.MarkovPolicy` (π ``(H, S, A)``),
- :class:`~clhf_exact.policy.AugmentedPolicy` (π_h(a | s, C_h) with the MDP and costs of its layered MDP),
- :class:`~clhf_exact.optimal.ConstrainedResult` (what :func:`~clhf_exact.optimal.solve_chance_constrained` and
  :func:`~clhf_exact.optimal.solve_expected_constrained` return, policy included),

to a NumPy ``.npz`` archive (written atomically, see :mod:`clhf_exact._files`) holding the arrays and a JSON header
(entry ``header``: a string) with ``format``, ``version``, ``kind`` and the scalar fields; :func:`load` reads it back
with ``allow_pickle=False`` and rebuilds the object through its own constructor, so every check applies again.

Exactness: costs are stored as their exact integers D·c and D·θ with the scale D (and the floats as given), and the
loaded :class:`Costs` must reproduce those integers, so ties ν = 0 survive. A cost-augmented policy stores the
nodes (s, status, D·C_h) of each layer next to its rows; :func:`load` rebuilds the layered MDP from the stored MDP
and costs and matches the nodes one to one (in whatever order the rebuilt structure has them), and refuses the
file if the node sets differ. A file of another format version, or not written here, raises ``ValueError`` naming
the file and the versions.
"""

from __future__ import annotations

import dataclasses
import json
import zipfile
from fractions import Fraction
from pathlib import Path

import numpy as np

from clhf_exact._files import atomic_write
from clhf_exact.costs import Costs
from clhf_exact.mdp import FiniteMDP
from clhf_exact.policy import AugmentedPolicy, MarkovPolicy
from clhf_exact.results import History

#: The ``format`` entry of every header.
FORMAT = "clhf-exact"
#: The version this module writes; a file of a version it cannot read is refused with an explanation. Version 2
#: stores a ConstrainedResult with the fields of the :mod:`clhf_exact.results` family (``multiplier``, ``optimum``,
#: ``relative_gap``, ``wall_time``, ``history``); version 1 files of the other kinds are unchanged and still read.
FORMAT_VERSION = 2
KINDS = ("FiniteMDP", "Costs", "MarkovPolicy", "AugmentedPolicy", "ConstrainedResult")


def save(path, obj) -> Path:
    """Write ``obj`` (a FiniteMDP, Costs, MarkovPolicy, AugmentedPolicy or ConstrainedResult) to ``path``.

    The file is an ``.npz`` archive (the name is used as given; ``.npz`` is the natural suffix), replaced atomically.
    Returns the path.
    """
    arrays: dict[str, np.ndarray] = {}
    header = {"format": FORMAT, "version": FORMAT_VERSION, "kind": _kind(obj)}
    header["content"] = _encode(obj, "", arrays)
    from clhf_exact import __version__

    header["package_version"] = __version__
    arrays["header"] = np.array(json.dumps(header, allow_nan=False))

    def write(handle) -> None:
        np.savez_compressed(handle, **arrays)

    return atomic_write(path, write)


def load(path, kind: str | None = None):
    """Read an object written by :func:`save`; ``kind`` (e.g. ``"Costs"``), if given, must be the file's kind.

    Raises:
        ValueError: naming the file, if it is not a file of this format, is of another format version, holds
            another kind than ``kind``, or its contents fail the object's checks (e.g. costs whose exact
            integers do not come back, a policy whose nodes do not match the rebuilt layered MDP).
    """
    path = Path(path)
    if kind is not None and kind not in KINDS:
        raise ValueError(f"kind: expected one of {KINDS} or None, got {kind!r}")
    try:
        with np.load(path, allow_pickle=False) as archive:
            arrays = {name: archive[name] for name in archive.files}
    except FileNotFoundError:
        raise
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as error:
        raise ValueError(f"{path}: expected a clhf_exact .npz file written by clhf_exact.save, could not read it "
                         f"({error})") from None
    if "header" not in arrays or arrays["header"].dtype.kind != "U" or arrays["header"].ndim != 0:
        raise ValueError(f"{path}: expected a clhf_exact .npz file written by clhf_exact.save, found no JSON header")
    try:
        header = json.loads(str(arrays["header"]))
    except json.JSONDecodeError as error:
        raise ValueError(f"{path}: the JSON header does not parse ({error})") from None
    if not isinstance(header, dict) or header.get("format") != FORMAT:
        found = header.get("format") if isinstance(header, dict) else header
        raise ValueError(f"{path}: expected format {FORMAT!r}, got {found!r}")
    version = header.get("version")
    if version == 1 and header.get("kind") == "ConstrainedResult":
        raise ValueError(
            f"{path}: a ConstrainedResult of format version 1 (written by clhf_exact "
            f"{header.get('package_version', '?')}) has the fields before the one result family (``multipliers`` for "
            f"``multiplier``, no ``optimum``/``relative_gap``/``wall_time``); this clhf_exact reads ConstrainedResult "
            f"files of version {FORMAT_VERSION} only: solve the problem again and save the new result"
        )
    if version not in (1, FORMAT_VERSION):
        raise ValueError(
            f"{path}: format version {version!r} (written by clhf_exact {header.get('package_version', '?')}) is not "
            f"readable by this clhf_exact, which reads version {FORMAT_VERSION}; load it with the clhf_exact release "
            "that wrote it and save it again from there in a form both read (e.g. the arrays themselves)"
        )
    if header.get("kind") not in KINDS:
        raise ValueError(f"{path}: expected a kind in {KINDS}, got {header.get('kind')!r}")
    if kind is not None and header["kind"] != kind:
        raise ValueError(f"{path}: expected a {kind}, the file holds a {header['kind']}")
    try:
        return _decode(header["kind"], header["content"], "", arrays)
    except (KeyError, TypeError) as error:
        raise ValueError(f"{path}: the file is incomplete or damaged ({type(error).__name__}: {error})") from None
    except ValueError as error:
        raise ValueError(f"{path}: {error}") from None


def _kind(obj) -> str:
    from clhf_exact.optimal import ConstrainedResult

    for cls in (FiniteMDP, Costs, MarkovPolicy, AugmentedPolicy, ConstrainedResult):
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
        return {"scale": int(obj.scale), "bounded": bool(obj.bounded),
                "denominator": None if obj.denominator is None else int(obj.denominator)}
    if kind == "MarkovPolicy":
        arrays[prefix + "probs"] = np.asarray(obj.probs)
        return {}
    if kind == "AugmentedPolicy":
        layered = obj.layered
        content = {"mdp": _encode(layered.mdp, prefix + "mdp.", arrays),
                   "costs": _encode(layered.costs, prefix + "costs.", arrays),
                   "collapse": bool(layered.collapse)}
        layers = layered.layers[:-1]
        arrays[prefix + "layer_sizes"] = np.array([layer.size for layer in layers], dtype=np.int64)
        arrays[prefix + "node_states"] = np.concatenate([layer.states for layer in layers])
        arrays[prefix + "node_status"] = np.concatenate([layer.status for layer in layers])
        arrays[prefix + "node_cumulative"] = np.concatenate([layer.cumulative for layer in layers])
        arrays[prefix + "probs"] = np.concatenate(obj.probs)
        return content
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


def _decode(kind: str, content: dict, prefix: str, arrays: dict):
    if kind == "FiniteMDP":
        mdp = FiniteMDP(arrays[prefix + "initial"], arrays[prefix + "transition"], arrays[prefix + "reward"],
                        int(content["horizon"]))
        if mdp.fingerprint != content["fingerprint"]:
            raise ValueError(f"the MDP's contents do not match the fingerprint stored with them "
                             f"({mdp.fingerprint} != {content['fingerprint']}): the file is damaged")
        return mdp
    if kind == "Costs":
        return _decode_costs(content, prefix, arrays)
    if kind == "MarkovPolicy":
        return MarkovPolicy(arrays[prefix + "probs"])
    if kind == "AugmentedPolicy":
        return _decode_augmented(content, prefix, arrays)
    from clhf_exact.optimal import ConstrainedResult

    values = dict(content["fields"])
    for name in content["arrays"]:
        array = arrays[prefix + name]
        values[name] = float(array) if array.ndim == 0 else array
    values["policy"] = _decode(content["policy_kind"], content["policy"], prefix + "policy.", arrays)
    values["history"] = History({key: arrays[f"{prefix}history.{key}"] for key in content["history"]})
    expected = {field.name for field in dataclasses.fields(ConstrainedResult)}
    if set(values) != expected:
        raise ValueError(f"the saved result has fields {sorted(set(values) ^ expected)} that this clhf_exact's "
                         "ConstrainedResult does not have (or lacks)")
    return ConstrainedResult(**values)


def _decode_costs(content: dict, prefix: str, arrays: dict) -> Costs:
    values, thresholds = arrays[prefix + "values"], arrays[prefix + "thresholds"]
    integer_values, integer_thresholds = arrays[prefix + "integer_values"], arrays[prefix + "integer_thresholds"]
    scale, bounded, denominator = int(content["scale"]), bool(content["bounded"]), content["denominator"]

    def matches(costs: Costs) -> bool:
        return (costs.scale == scale and np.array_equal(costs.integer_values, integer_values)
                and np.array_equal(costs.integer_thresholds, integer_thresholds))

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
        raise ValueError(f"the costs do not come back exactly (scale {costs.scale} vs stored {scale}): the file is "
                         "damaged")
    return costs


def _decode_augmented(content: dict, prefix: str, arrays: dict) -> AugmentedPolicy:
    from clhf_exact.augmented import build_layered_mdp, layered_mdp

    mdp = _decode("FiniteMDP", content["mdp"], prefix + "mdp.", arrays)
    costs = _decode("Costs", content["costs"], prefix + "costs.", arrays)
    collapse = bool(content["collapse"])
    layered = layered_mdp(mdp, costs) if collapse else build_layered_mdp(mdp, costs, collapse=False)
    sizes = arrays[prefix + "layer_sizes"]
    if len(sizes) != mdp.horizon:
        raise ValueError(f"the policy has {len(sizes)} layers, expected H = {mdp.horizon}")
    bounds = np.concatenate([[0], np.cumsum(sizes)])
    states, status = arrays[prefix + "node_states"], arrays[prefix + "node_status"]
    cumulative, probs = arrays[prefix + "node_cumulative"], arrays[prefix + "probs"]
    tables = []
    for h in range(mdp.horizon):
        layer = layered.layers[h]
        part = slice(bounds[h], bounds[h + 1])
        saved = _node_columns(states[part], status[part], cumulative[part])
        rebuilt = _node_columns(layer.states, layer.status, layer.cumulative)
        saved_order, rebuilt_order = np.lexsort(saved.T[::-1]), np.lexsort(rebuilt.T[::-1])
        if saved.shape != rebuilt.shape or not np.array_equal(saved[saved_order], rebuilt[rebuilt_order]):
            raise ValueError(f"the policy's nodes of layer h = {h} ({len(saved)}) do not match those of the layered "
                             f"MDP rebuilt from the stored MDP and costs ({len(rebuilt)})")
        table = np.empty((layer.size, mdp.n_actions))
        table[rebuilt_order] = probs[part][saved_order]
        tables.append(table)
    return AugmentedPolicy(layered, tuple(tables))


def _node_columns(states: np.ndarray, status: np.ndarray, cumulative: np.ndarray) -> np.ndarray:
    """int64 ``(n_h, 2 + N)``: one row (state, status, D·C) per node."""
    return np.column_stack([states.astype(np.int64), status.astype(np.int64),
                            cumulative.astype(np.int64).reshape(len(states), -1)])
