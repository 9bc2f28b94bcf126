"""A damaged or crafted file gives back the saved object or a ValueError naming the file.

Nothing else: not ``zlib.error``, ``tokenize.TokenError``, ``RuntimeError`` ("encrypted"), ``NotImplementedError``,
``OverflowError``, ``ZeroDivisionError``, ``RecursionError``, ``IndexError`` or a ``MemoryError`` from an array
header announcing 16 GiB. Seeded single-bit flips of a saved C-CMDP result, (a) anywhere in the archive, (b) in
its zip records (local headers, central directory), (c) in the uncompressed members re-zipped with valid CRCs (so
that clhf_exact's own checks, not the zip CRC, must catch them), then the crafted headers of the issue.
"""

from __future__ import annotations

import dataclasses
import io
import json
import struct
import zipfile

import numpy as np
import pytest

import clhf_exact as ce
from clhf_exact.testing import random_costs, random_mdp

FLIPS_ANYWHERE, FLIPS_IN_RECORDS, FLIPS_IN_MEMBERS = 300, 150, 300


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    rng = np.random.default_rng(7)
    mdp = random_mdp(rng, 3, 2, 3)
    costs = random_costs(rng, mdp, 1)
    result = ce.solve_chance_constrained(mdp, costs, min(1.0, ce.min_violation_probability(mdp, costs) + 0.1))
    path = ce.save(tmp_path_factory.mktemp("fuzz") / "result.npz", result)
    return result, path.read_bytes()


def _equal(a: ce.ConstrainedResult, b) -> bool:
    if not isinstance(b, ce.ConstrainedResult):
        return False
    for field in dataclasses.fields(a):
        x, y = getattr(a, field.name), getattr(b, field.name)
        if field.name == "policy":
            same = (
                type(x) is type(y)
                and x.layered.mdp.fingerprint == y.layered.mdp.fingerprint
                and x.layered.costs.fingerprint == y.layered.costs.fingerprint
                and all(np.array_equal(p, q) for p, q in zip(x.probs, y.probs, strict=True))
            )
        elif field.name == "history":
            same = dict(x) == dict(y)
        elif isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
            same = np.array_equal(x, y, equal_nan=True)
        else:
            same = x == y or (isinstance(x, float) and isinstance(y, float) and np.isnan(x) and np.isnan(y))
        if not same:
            return False
    return True


def _outcome(path, data: bytes, original) -> str:
    """``"equal"`` or ``"refused"``; anything else fails the test with what happened."""
    path.write_bytes(data)
    try:
        back = ce.load(path)
    except ValueError as error:
        assert str(path) in str(error), f"the ValueError does not name the file: {error}"
        return "refused"
    assert _equal(original, back), "a damaged file loaded as a different object"
    return "equal"


def _flip(data: bytes, bit: int) -> bytes:
    changed = bytearray(data)
    changed[bit // 8] ^= 1 << (bit % 8)
    return bytes(changed)


def _record_bits(data: bytes) -> np.ndarray:
    """The bit positions of the zip's local file headers (with names) and of its central directory."""
    with zipfile.ZipFile(io.BytesIO(data)) as archive:
        members = archive.infolist()
    spans = [(m.header_offset, m.header_offset + 30 + len(m.filename.encode())) for m in members]
    (directory_start,) = struct.unpack("<I", data[data.rfind(b"PK\x05\x06") + 16 :][:4])
    spans.append((directory_start, len(data)))
    return np.concatenate([np.arange(8 * start, 8 * end) for start, end in spans])


def test_single_bit_flips_anywhere_in_the_archive(saved, tmp_path):
    result, data = saved
    rng = np.random.default_rng(22)
    anywhere = rng.choice(8 * len(data), FLIPS_ANYWHERE, replace=False)
    records = rng.choice(_record_bits(data), FLIPS_IN_RECORDS, replace=False)
    outcomes = [
        _outcome(tmp_path / "flipped.npz", _flip(data, int(bit)), result) for bit in np.concatenate([anywhere, records])
    ]
    # Both outcomes occur (a flipped timestamp changes nothing, a flipped data byte fails its CRC): the test can fail.
    assert outcomes.count("refused") > FLIPS_ANYWHERE // 2 and "equal" in outcomes


def test_single_bit_flips_inside_the_members_are_caught_without_the_zip_crc(saved, tmp_path):
    result, data = saved
    with zipfile.ZipFile(io.BytesIO(data)) as archive:
        members = {info.filename: archive.read(info) for info in archive.infolist()}
    names = sorted(members)
    sizes = np.array([8 * len(members[name]) for name in names])
    rng = np.random.default_rng(23)
    outcomes = []
    for position in rng.choice(sizes.sum(), FLIPS_IN_MEMBERS, replace=False):
        index = int(np.searchsorted(np.cumsum(sizes), position, side="right"))
        bit = int(position - (sizes[:index].sum()))
        changed = dict(members, **{names[index]: _flip(members[names[index]], bit)})
        buffer = io.BytesIO()
        with zipfile.ZipFile(buffer, "w", zipfile.ZIP_DEFLATED) as archive:
            for name in names:
                archive.writestr(name, changed[name])
        outcomes.append(_outcome(tmp_path / "rezipped.npz", buffer.getvalue(), result))
    # A flip in a member's data changes the object, so all but a few (a flip in a JSON space) must be refused.
    assert outcomes.count("refused") >= FLIPS_IN_MEMBERS * 0.9


def _members(data: bytes) -> dict[str, np.ndarray]:
    with np.load(io.BytesIO(data), allow_pickle=False) as archive:
        return {name: archive[name] for name in archive.files}


def _write(path, arrays: dict, header_text: str | None = None) -> None:
    arrays = dict(arrays)
    if header_text is not None:
        arrays["header"] = np.array(header_text)
    np.savez(path, **arrays)


def _edited(data: bytes, change) -> tuple[dict, str]:
    """The members and a header text after ``change(header, arrays)`` (the checksum dropped: a crafted file)."""
    arrays = _members(data)
    header = json.loads(str(arrays["header"]))
    header.pop("digest")
    change(header, arrays)
    return arrays, json.dumps(header)


CRAFTED = {
    "horizon 1e400": lambda h, a: h["content"]["policy"]["mdp"].update(horizon="HORIZON"),
    "scale 0": lambda h, a: h["content"]["policy"]["costs"].update(scale=0),
    "horizon 3.7": lambda h, a: h["content"]["policy"]["mdp"].update(horizon=3.7),
    "version true": lambda h, a: h.update(version=True),
    "version 1.0": lambda h, a: h.update(version=1.0),
    "version 2.0": lambda h, a: h.update(version=2.0),
    "bounded 1": lambda h, a: h["content"]["policy"]["costs"].update(bounded=1),
    "policy one row short": lambda h, a: a.update({"policy.probs": a["policy.probs"][:-1]}),
    "status 12345": lambda h, a: h["content"]["fields"].update(status=12345),
    "array-valued value": lambda h, a: a.update(value=np.zeros(3)),
    "layer sizes negative": lambda h, a: a.update({"policy.layer_sizes": -a["policy.layer_sizes"]}),
    "content a list": lambda h, a: h.update(content=[1, 2]),
}


@pytest.mark.parametrize("name", sorted(CRAFTED))
def test_crafted_headers_are_refused_naming_the_file(saved, tmp_path, name):
    _, data = saved
    arrays, text = _edited(data, CRAFTED[name])
    text = text.replace('"HORIZON"', "1e400")
    path = tmp_path / "crafted.npz"
    _write(path, arrays, text)
    with pytest.raises(ValueError, match=str(path)):
        ce.load(path)


def test_deeply_nested_header_and_huge_announced_array_are_refused(saved, tmp_path):
    _, data = saved
    nested = tmp_path / "nested.npz"
    _write(
        nested,
        _members(data),
        '{"format": "clhf-exact", "version": 2, "kind": "FiniteMDP", "content": ' + "[" * 100_000 + "]" * 100_000 + "}",
    )
    with pytest.raises(ValueError, match=f"{nested}: the JSON header does not parse"):
        ce.load(nested)
    header = io.BytesIO()
    np.lib.format.write_array_header_1_0(header, {"descr": "<f8", "fortran_order": False, "shape": (2**31,)})
    huge = tmp_path / "huge.npz"
    with zipfile.ZipFile(huge, "w", zipfile.ZIP_DEFLATED) as archive:
        archive.writestr("header.npy", header.getvalue() + bytes(1000))
    with pytest.raises(ValueError, match=r"huge.npz: .*announces shape \(2147483648,\) .* but it holds 1000 bytes"):
        ce.load(huge)


def test_the_untouched_file_loads_equal(saved, tmp_path):
    result, data = saved
    assert _outcome(tmp_path / "same.npz", data, result) == "equal"
