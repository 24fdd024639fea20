"""zarr artifact layer: round trip, validation, damage detection, atomic replacement."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from pipeline.artifacts import ArtifactError, read_store, write_store


def _labels(n: int = 5, fill: float = 1.0) -> dict[str, np.ndarray]:
    return {
        "first": np.arange(n),
        "second": np.arange(n) + 1,
        "label": np.full(n, fill, np.float32),
        "raw_score": np.linspace(0, 1, n, dtype=np.float32),
        "oracle_label": np.zeros(n, np.float32),
    }


ATTRS = {"method": "cpa", "source_task": "faucet-close", "target_task": "window-open", "params": {"k": (2, 3)}}


def test_round_trip(tmp_path):
    path = write_store(tmp_path / "l.zarr", "labels", _labels(), ATTRS)
    store = read_store(path, "labels")
    for name, array in _labels().items():
        np.testing.assert_array_equal(store[name], array)
        assert store[name].dtype == array.dtype
    assert store.attrs["params"] == {"k": [2, 3]} and store.attrs["schema_version"] == 1
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")], "temporary siblings left behind"


def test_few_files_for_a_large_array(tmp_path):
    n = 200_000
    arrays = {
        "observations": np.zeros((n, 39), np.float32),
        "actions": np.zeros((n, 4), np.float32),
        "rewards": np.zeros(n, np.float32),
        "success": np.zeros(n, bool),
        "terminals": np.zeros(n, bool),
        "timeouts": np.zeros(n, bool),
        "episode_id": np.zeros(n, np.int64),
        "segment_start": np.zeros(10, np.int64),
    }
    attrs = {"task": "t", "segment_length": 5, "obs_dim": 39, "action_dim": 4, "collector": "scripted"}
    path = write_store(tmp_path / "t.zarr", "target", arrays, attrs)
    assert sum(1 for p in path.rglob("*") if p.is_file()) < 30


@pytest.mark.parametrize(
    "mutate, message",
    [
        (lambda a: a.pop("raw_score"), "missing array 'raw_score'"),
        (lambda a: a.update(label=np.ones((5, 2), np.float32)), "'label' has 2 dims"),
        (lambda a: a.update(first=np.arange(4)), "'first' has 4"),
        (lambda a: a.update(first=np.arange(5.0)), "'first' has dtype float64"),
        (lambda a: a.update(label=np.full(5, np.nan, np.float32)), "NaN"),
    ],
)
def test_write_rejects_schema_violations(tmp_path, mutate, message):
    arrays = _labels()
    mutate(arrays)
    with pytest.raises(ArtifactError, match=message):
        write_store(tmp_path / "l.zarr", "labels", arrays, ATTRS)
    assert not (tmp_path / "l.zarr").exists()


def test_missing_attribute_and_wrong_kind(tmp_path):
    path = write_store(tmp_path / "l.zarr", "labels", _labels(), {"method": "cpa"})
    with pytest.raises(ArtifactError, match="missing attributes"):
        read_store(path, "labels")
    path = write_store(tmp_path / "m.zarr", "labels", _labels(), ATTRS)
    with pytest.raises(ArtifactError, match="expected 'target'"):
        read_store(path, "target")


def test_not_a_store(tmp_path):
    with pytest.raises(ArtifactError, match=r"nothing\.zarr: not a zarr store"):
        read_store(tmp_path / "nothing.zarr", "labels")


def test_truncated_store_names_the_array(tmp_path):
    path = write_store(tmp_path / "l.zarr", "labels", _labels(), ATTRS)
    for chunk in (path / "label" / "c").rglob("*"):
        if chunk.is_file():
            chunk.unlink()
    with pytest.raises(ArtifactError, match=r"l\.zarr: array 'label' has 0 of 1 chunk files"):
        read_store(path, "labels")


def test_corrupt_chunk_names_the_array(tmp_path):
    path = write_store(tmp_path / "l.zarr", "labels", _labels(), ATTRS)
    chunk = next(p for p in (path / "raw_score" / "c").rglob("*") if p.is_file())
    chunk.write_bytes(b"garbage" * 3)
    with pytest.raises(ArtifactError, match="'raw_score' is unreadable"):
        read_store(path, "labels")


def test_corrupt_metadata(tmp_path):
    path = write_store(tmp_path / "l.zarr", "labels", _labels(), ATTRS)
    (path / "zarr.json").write_text("{not json")
    with pytest.raises(ArtifactError, match="cannot open store"):
        read_store(path, "labels")


def test_rewrite_replaces_atomically(tmp_path):
    path = tmp_path / "l.zarr"
    write_store(path, "labels", _labels(fill=0.0), ATTRS)
    write_store(path, "labels", _labels(fill=1.0), ATTRS)
    assert read_store(path, "labels")["label"].tolist() == [1.0] * 5
    assert sorted(p.name for p in tmp_path.iterdir()) == ["l.zarr"]


WRITER = """
import sys, numpy as np
from pipeline.artifacts import write_store
n = 3_000_000  # large enough that the write takes a while
labels = (np.random.randint(0, 3, n) / 2).astype(np.float32)  # 0, 0.5 or 1
arrays = {"first": np.arange(n), "second": np.arange(n), "label": labels,
          "raw_score": np.random.rand(n).astype(np.float32), "oracle_label": labels}
print("writing", flush=True)
for _ in range(50):
    write_store(sys.argv[1], "labels", arrays, {"method": "x", "source_task": "a", "target_task": "b"})
"""


def test_killed_writer_leaves_previous_store_readable(tmp_path):
    path = tmp_path / "l.zarr"
    write_store(path, "labels", _labels(fill=0.5), ATTRS)
    proc = subprocess.Popen([sys.executable, "-c", WRITER, str(path)], stdout=subprocess.PIPE, cwd=Path(__file__).parents[1])
    assert proc.stdout.readline().strip() == b"writing"
    deadline = time.time() + 60
    while not any(p.name.startswith(".l.zarr.tmp") for p in tmp_path.iterdir()):
        assert time.time() < deadline and proc.poll() is None, "writer never started its temporary store"
        time.sleep(0.005)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    store = read_store(path, "labels")  # either the old store or a complete new one, never half
    assert len(store["label"]) in (5, 3_000_000)
    # a rerun removes the killed writer's temporary store and publishes a fresh one
    write_store(path, "labels", _labels(fill=1.0), ATTRS)
    assert read_store(path, "labels")["label"].tolist() == [1.0] * 5
    assert sorted(p.name for p in tmp_path.iterdir()) == ["l.zarr"]


def test_interrupted_swap_is_recovered(tmp_path):
    path = tmp_path / "l.zarr"
    write_store(path, "labels", _labels(fill=0.5), ATTRS)
    path.rename(tmp_path / ".l.zarr.old-deadbeef")  # as if killed between the two renames
    write_store(tmp_path / "other.zarr", "labels", _labels(), ATTRS)  # unrelated stores untouched
    write_store(path, "labels", _labels(fill=1.0), ATTRS)
    assert read_store(path, "labels")["label"].tolist() == [1.0] * 5
    assert sorted(p.name for p in tmp_path.iterdir()) == ["l.zarr", "other.zarr"]
