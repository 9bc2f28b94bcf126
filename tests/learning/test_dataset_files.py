"""``FeedbackDataset`` files are written atomically and a bad file is a clear ``ValueError``.

A truncated ``.npz`` used to raise ``BadZipFile``/``EOFError`` from deep inside numpy; every way a file can be
wrong must now name the file and say what is wrong with it.
"""

from __future__ import annotations

import re

import numpy as np
import pytest

from clhf_exact.learning import feedback
from clhf_exact.learning.feedback import DATASET_FORMAT, FeedbackDataset


def _dataset(rng: np.random.Generator, n_items: int = 40, horizon: int = 5) -> FeedbackDataset:
    nu = rng.integers(-3, 4, size=n_items) / 7
    return FeedbackDataset(
        rng.integers(0, 4, size=(n_items, horizon + 1)),
        rng.integers(0, 3, size=(n_items, horizon)),
        np.where(rng.random(n_items) < 0.5, 1, -1),
        nu,
    )


def _fields(dataset: FeedbackDataset) -> dict:
    return {
        "format": np.array(DATASET_FORMAT),
        "states": dataset.states,
        "actions": dataset.actions,
        "labels": dataset.labels,
        "nu": dataset.nu,
    }


def test_round_trip_is_exact_and_leaves_no_temporary(tmp_path):
    dataset = _dataset(np.random.default_rng(0))
    written = dataset.save(tmp_path / "sub" / "data")
    assert written == tmp_path / "sub" / "data.npz"
    loaded = FeedbackDataset.load(written)
    for name in ("states", "actions", "labels", "nu"):
        np.testing.assert_array_equal(getattr(loaded, name), getattr(dataset, name))
        assert getattr(loaded, name).dtype == getattr(dataset, name).dtype
    # A second save replaces the file in place.
    other = _dataset(np.random.default_rng(1))
    assert other.save(written) == written
    np.testing.assert_array_equal(FeedbackDataset.load(written).nu, other.nu)
    assert sorted(p.name for p in (tmp_path / "sub").iterdir()) == ["data.npz"]


@pytest.mark.parametrize("fraction", [0.0, 0.05, 0.3, 0.5, 0.9, 0.99])
def test_truncated_file_is_a_value_error_naming_it(tmp_path, fraction):
    path = _dataset(np.random.default_rng(2)).save(tmp_path / "data.npz")
    content = path.read_bytes()
    path.write_bytes(content[: int(len(content) * fraction)])
    with pytest.raises(ValueError, match=re.escape(str(path)) + ".*truncated or corrupt"):
        FeedbackDataset.load(path)


def test_corrupt_bytes_are_a_value_error(tmp_path):
    path = _dataset(np.random.default_rng(3)).save(tmp_path / "data.npz")
    content = bytearray(path.read_bytes())
    # Flip bytes inside the stored arrays (past the first local header): the CRC check fails on reading.
    for index in range(200, 260):
        content[index] ^= 0xFF
    path.write_bytes(bytes(content))
    with pytest.raises(ValueError, match=re.escape(str(path)) + ".*(truncated or corrupt|corrupt)"):
        FeedbackDataset.load(path)
    path.write_text("not an archive")
    with pytest.raises(ValueError, match=re.escape(str(path))):
        FeedbackDataset.load(path)


def test_missing_file_names_it(tmp_path):
    with pytest.raises(FileNotFoundError, match=re.escape(str(tmp_path / "absent.npz"))):
        FeedbackDataset.load(tmp_path / "absent.npz")


def _broken(dataset: FeedbackDataset, **changes) -> dict:
    fields = _fields(dataset)
    fields.update(changes)
    return {name: value for name, value in fields.items() if value is not None}


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"nu": None}, r"missing \['nu'\]"),
        ({"format": None, "labels": None}, r"missing \['format', 'labels'\]"),
        (
            {"format": np.array("clhf_exact.FeedbackDataset/0")},
            r"format version .*FeedbackDataset/1.*got 'clhf_exact.FeedbackDataset/0'",
        ),
        ({"format": np.array(1)}, r"format version .*got 1"),
        ({"states": np.zeros((40, 6))}, r"field 'states': expected an integer array, got dtype float64"),
        ({"nu": np.zeros(40, dtype=np.int64)}, r"field 'nu': expected a float array, got dtype int64"),
        ({"labels": np.array(["+1"] * 40)}, r"field 'labels': expected an integer array"),
        (
            {"actions": np.zeros((40, 4), dtype=np.int64)},
            r"actions: expected shape \(K, H\) = \(40, 5\), got \(40, 4\)",
        ),
        ({"states": np.zeros(40, dtype=np.int64)}, r"states: expected 2 dimensions"),
        ({"nu": np.full(40, np.nan)}, r"nu: expected finite values, got nan"),
        ({"labels": np.zeros(40, dtype=np.int8)}, r"labels: expected values in \{-1, \+1\}, got 0"),
        ({"states": -np.ones((40, 6), dtype=np.int64)}, r"expected non-negative indices"),
    ],
)
def test_malformed_content_is_a_value_error_naming_the_file(tmp_path, change, message):
    path = tmp_path / "bad.npz"
    np.savez(path, **_broken(_dataset(np.random.default_rng(4)), **change))
    with pytest.raises(ValueError, match=re.escape(str(path)) + ".*" + message):
        FeedbackDataset.load(path)


def test_pickled_members_and_plain_npy_are_refused(tmp_path):
    dataset = _dataset(np.random.default_rng(5))
    path = tmp_path / "objects.npz"
    np.savez(path, **_broken(dataset, nu=np.array([object()] * 40)))
    with pytest.raises(ValueError, match=re.escape(str(path)) + ".*corrupt or not a FeedbackDataset"):
        FeedbackDataset.load(path)
    single = tmp_path / "single.npy"
    np.save(single, dataset.states)
    with pytest.raises(ValueError, match=re.escape(str(single)) + ".*expected an .npz archive"):
        FeedbackDataset.load(single)


def test_failed_save_keeps_the_old_file_and_no_temporary(tmp_path, monkeypatch):
    old = _dataset(np.random.default_rng(6))
    path = old.save(tmp_path / "data.npz")

    def dies_halfway(handle, **arrays):
        handle.write(b"PK\x03\x04 half an archive")
        raise KeyboardInterrupt

    monkeypatch.setattr(feedback.np, "savez", dies_halfway)
    with pytest.raises(KeyboardInterrupt):
        _dataset(np.random.default_rng(7)).save(path)
    monkeypatch.undo()
    np.testing.assert_array_equal(FeedbackDataset.load(path).nu, old.nu)
    assert [p.name for p in tmp_path.iterdir()] == ["data.npz"]
